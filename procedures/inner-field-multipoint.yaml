# Inner field, method 1: multi-point positioning (docs/methods.md §6). A tracker inside measures the
# calibrated outer ERS points through the openings; best fit locates it (RMS/max tolerances and
# the containment check); it measures the inner ERS points N rounds. Lengths in mm.
name: inner-field-multipoint
version: 1
title: Inner field, method 1 (multi-point positioning)
description: >
  Locates a tracker inside on >= 3 outer ERS points of the external field and calibrates the
  inner ERS points. Publishes `inner/multipoint`.
parameters:
  outer_ers: {type: points, default: [ERS1, ERS2, ERS3, ERS4], description: outer ERS points seen through the openings (>= 3)}
  inner_ers: {type: points, default: [ERS5, ERS6, ERS7, ERS8], description: inner ERS points to calibrate}
  rounds: {type: integer, min: 3, default: 3}
  fit_rms_tol_mm: {type: length, default: 0.05, unit: mm, description: RMS of the station best fit}
  fit_max_tol_mm: {type: length, default: 0.10, unit: mm, description: largest residual of the station best fit}
  round_tol_mm: {type: length, default: 0.10, unit: mm, description: max |deviation from the mean| per axis of the rounds}
stations:
  IN:
    title: Tracker inside (no level needed)
    level: none
    sees: [$outer_ers, $inner_ers]
    instruction: >
      Set the tracker up inside where it sees at least three (preferably all four) outer ERS
      points through the openings and all inner ERS points.
steps:
  - id: setup-in
    kind: station
    station: IN
    title: Set up the tracker inside
    instruction: Place the tracker inside where it sees at least three (better four) outer ERS points through the openings and all inner ERS points.
  - id: measure-in
    kind: measure
    station: IN
    title: Measure the outer ERS (through the openings) and the inner ERS points
    points: [$outer_ers, $inner_ers]
    rounds: $rounds
    instruction: Each round, measure the outer ERS points through the openings, then the inner ERS points.
  - id: locate-in
    kind: locate
    title: Locate the inside station on the external field (best fit)
    instruction: fieldcal locates the station on the external field by best fit; the inner ERS points should lie inside the hull of the ERS points used (Abbe principle).
    measure: measure-in
    field: external
    points: $outer_ers
    targets: $inner_ers
    dof: [tx, ty, tz, rx, ry, rz]   # a free rigid fit: 3 translations + 3 rotations
    rms_tol: $fit_rms_tol_mm
    max_tol: $fit_max_tol_mm
  - id: average-in
    kind: average
    title: Inner ERS nominals (mean of rounds)
    instruction: The inner ERS nominals are the mean of the rounds; each axis must repeat within the round tolerance.
    measure: [measure-in]
    transforms: locate-in
    points: $inner_ers
    round_tol: $round_tol_mm
  - id: publish-inner
    kind: publish
    title: Publish the inner field (method 1)
    instruction: The inner field by method 1 is published for the consistency check.
    field: inner/multipoint
    source: average-in
