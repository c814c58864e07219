# Network adjustment (docs/network.md): levelled tracker stations measure common points; every
# station pose and every point is solved in one weighted least-squares adjustment (Hz, V, D of
# each shot weighted by the campaign's instrument model), gross errors are removed by data
# snooping (Baarda w, Sidak), and the adjusted points are published with their covariance.
# Three stations are shipped; a network with more stations adds station blocks and measure
# steps in a copy of this recipe (or uses `fieldcal adjust network.yaml` for any number).
name: network-adjustment
version: 1
title: Network adjustment of levelled tracker stations
description: >
  Three levelled stations measure the same points. fieldcal adjusts them together (free datum
  over the datum points), tests sigma0 and every observation, removes and names gross errors
  and publishes the field `network` with the covariance of every point.
parameters:
  points: {type: points, default: [P01, P02, P03, P04, P05, P06, P07, P08], description: the points every station measures}
  datum_points: {type: points, default: [P01, P02, P03, P04], description: points carrying the free datum (inner constraints)}
  rounds: {type: integer, min: 1, default: 1, description: rounds of measurement per station}
  alpha: {type: number, default: 0.05, description: level of the global test and family-wise level of the outlier tests}
  sigma_hz_arcsec: {type: number, default: 0, description: overrides the instrument model's Hz term when > 0}
  sigma_v_arcsec: {type: number, default: 0, description: overrides the instrument model's V term when > 0}
  sigma_transverse_mm: {type: number, default: 0, description: overrides the transverse term when > 0}
  sigma_d_mm: {type: number, default: 0, description: overrides the distance term when > 0}
  sigma_d_ppm: {type: number, default: 0, description: overrides the distance ppm term when > 0}
  sigma_level_arcsec: {type: number, default: 0, description: the level's sigma per axis; > 0 adjusts the stations as 6-DOF with the level as an observation}
stations:
  ST1:
    title: Levelled tracker, station 1
    level: required
    sees: $points
    instruction: Set the tracker up where it sees the points; level it; warm it up and check the SMR on the home point.
  ST2:
    title: Levelled tracker, station 2
    level: required
    sees: $points
    instruction: Move the tracker to the second station, away from the first; level it.
  ST3:
    title: Levelled tracker, station 3
    level: required
    sees: $points
    instruction: Move the tracker to the third station, off the line of the first two; level it.
steps:
  - {id: setup-st1, kind: station, station: ST1, title: Set up station 1, instruction: Place and warm up the tracker at station 1.}
  - {id: level-st1, kind: level, station: ST1, title: Level station 1, instruction: Level the tracker; enter the level reading.}
  - id: measure-st1
    kind: measure
    station: ST1
    title: Measure the points from station 1
    points: $points
    rounds: $rounds
    instruction: Measure every point once per round; export each round (or all rounds in one file).
  - {id: setup-st2, kind: station, station: ST2, title: Set up station 2, instruction: Place and warm up the tracker at station 2.}
  - {id: level-st2, kind: level, station: ST2, title: Level station 2, instruction: Level the tracker; enter the level reading.}
  - id: measure-st2
    kind: measure
    station: ST2
    title: Measure the points from station 2
    points: $points
    rounds: $rounds
    instruction: Measure every point once per round; export each round (or all rounds in one file).
  - {id: setup-st3, kind: station, station: ST3, title: Set up station 3, instruction: Place and warm up the tracker at station 3.}
  - {id: level-st3, kind: level, station: ST3, title: Level station 3, instruction: Level the tracker; enter the level reading.}
  - id: measure-st3
    kind: measure
    station: ST3
    title: Measure the points from station 3
    points: $points
    rounds: $rounds
    instruction: Measure every point once per round; export each round (or all rounds in one file).
  - id: adjust
    kind: adjust
    title: Adjust the network and publish the points
    instruction: >
      fieldcal adjusts all stations and points together, tests sigma0 (global chi-square test)
      and every observation (Baarda w, Sidak), removes and names gross errors, and publishes
      the field `network` with the covariance of every point.
    measure: [measure-st1, measure-st2, measure-st3]
    levels: [level-st1, level-st2, level-st3]
    points: $points
    datum: $datum_points
    field: network
    alpha: $alpha
    sigma_hz_arcsec: $sigma_hz_arcsec
    sigma_v_arcsec: $sigma_v_arcsec
    sigma_transverse_mm: $sigma_transverse_mm
    sigma_d_mm: $sigma_d_mm
    sigma_d_ppm: $sigma_d_ppm
    sigma_level_arcsec: $sigma_level_arcsec
