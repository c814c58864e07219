# Self-calibration of laser multilateration stations from their mutual distances
# (docs/methods.md §8; Hu et al. 2014). The stations measure each other (repeats allowed, each with a
# sigma); the calibration puts M1 at the origin, M2 on +x, M3 in the xy plane (y > 0) and M4
# above it (z > 0), with the rigorous covariance. Lengths in mm.
name: station-self-calibration
version: 1
title: Multilateration station self-calibration
description: >
  Stations measure their mutual distances; fieldcal solves the station coordinates (closed
  form for 4 stations, weighted least squares otherwise), accepts on the distance residuals and
  publishes the field `multilateration/stations` with its covariance.
parameters:
  stations: {type: points, default: [M1, M2, M3, M4], description: the measurement stations in datum order}
  sigma_d_mm: {type: length, default: 0.01, unit: mm, description: distance standard uncertainty where the table gives none}
  residual_tol_mm: {type: length, default: 0.05, unit: mm, description: largest |computed - measured| distance}
stations:
  SYS:
    title: The multilateration system (all stations)
    level: none
    sees: $stations
    instruction: >
      Set up the measurement stations around the measurement volume, not coplanar. Let each
      station measure the distance to every other station (several rounds if you can) and
      export the table from,to,distance[,sigma] in mm.
steps:
  - id: setup-sys
    kind: station
    station: SYS
    title: Set up the measurement stations
    instruction: Place the measurement stations around the volume, not coplanar, and let them warm up.
  - id: distances
    kind: distances
    station: SYS
    title: Import the station-to-station distances
    instruction: Let every station measure the distance to every other station (several rounds if you can) and export the table from,to,distance[,sigma] in mm.
  - id: calibrate
    kind: selfcal
    title: Self-calibrate the station coordinates
    instruction: fieldcal solves the station coordinates (datum 3-2-1) with the rigorous covariance; every distance residual must be within the tolerance.
    distances: distances
    stations: $stations
    sigma_d: $sigma_d_mm
    residual_tol: $residual_tol_mm
  - id: publish-stations
    kind: publish
    title: Publish the station coordinates
    instruction: The station coordinates are published with their covariance for later steps.
    field: multilateration/stations
    source: calibrate
