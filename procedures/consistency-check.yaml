# Inside/outside consistency check (docs/methods.md §7). A station outside located on the outer ERS
# points and a station inside located on the inner ERS points of each published inner field
# both measure the check points N rounds. Per method, point and axis: signed and absolute
# difference of the means (inside - outside) and the largest difference among all 2N
# measurements, each against its tolerance. Lengths in mm.
name: consistency-check
version: 1
title: Inside/outside consistency check
description: >
  Compares check points measured from outside (external field) and from inside (each inner
  field method). The seed experiment found means within 0.10 mm and all measurements within
  0.14 mm.
parameters:
  outer_ers: {type: points, default: [ERS1, ERS2, ERS3, ERS4]}
  inner_ers: {type: points, default: [ERS5, ERS6, ERS7, ERS8]}
  check_points: {type: points, default: [P1, P2, P3, P4]}
  methods: {type: choices, choices: [multipoint, two-point-level, two-station], default: [multipoint, two-point-level, two-station], description: inner-field methods to check (fields inner/<method>)}
  rounds: {type: integer, min: 3, default: 3}
  fit_rms_tol_mm: {type: length, default: 0.05, unit: mm}
  fit_max_tol_mm: {type: length, default: 0.10, unit: mm}
  round_tol_mm: {type: length, default: 0.10, unit: mm, description: repeatability of the outside check-point rounds}
  mean_tol_mm: {type: length, default: 0.10, unit: mm, description: "|mean inside - mean outside| per axis"}
  all_tol_mm: {type: length, default: 0.15, unit: mm, description: largest difference among all 2N measurements per axis}
stations:
  OUT:
    title: Tracker outside
    level: none
    sees: [$outer_ers, $check_points]
    instruction: Set the tracker up outside where it sees the outer ERS points and the check points.
  IN:
    title: Tracker inside
    level: none
    sees: [$inner_ers, $check_points]
    instruction: Set the tracker up inside where it sees the inner ERS points and the check points.
steps:
  - id: setup-out
    kind: station
    station: OUT
    title: Set up the tracker outside
    instruction: Place a tracker outside where it sees the outer ERS points and the check points.
  - id: measure-out
    kind: measure
    station: OUT
    title: Measure the outer ERS and the check points from outside
    instruction: Each round, measure the outer ERS points, then the check points, without moving the tracker.
    points: [$outer_ers, $check_points]
    rounds: $rounds
  - id: locate-out
    kind: locate
    title: Locate the outside station on the external field
    instruction: fieldcal locates the outside station on the external field by best fit.
    measure: measure-out
    field: external
    points: $outer_ers
    targets: $check_points
    dof: [tx, ty, tz, rx, ry, rz]   # a free rigid fit: 3 translations + 3 rotations
    rms_tol: $fit_rms_tol_mm
    max_tol: $fit_max_tol_mm
  - id: average-out
    kind: average
    title: Check points from outside (mean of rounds)
    instruction: The check points from outside are the mean of the rounds in the assembly frame.
    measure: [measure-out]
    transforms: locate-out
    points: $check_points
    round_tol: $round_tol_mm
  - id: setup-in
    kind: station
    station: IN
    title: Set up the tracker inside
    instruction: Place a tracker inside where it sees the inner ERS points and the same check points.
  - id: measure-in
    kind: measure
    station: IN
    title: Measure the inner ERS and the check points from inside
    instruction: Each round, measure the inner ERS points, then the check points.
    points: [$inner_ers, $check_points]
    rounds: $rounds
  - id: consistency
    kind: consistency
    title: Compare inside and outside per inner-field method
    instruction: For each published inner field, fieldcal locates the inside station on it and compares the check points with outside - the signed mean differences and the largest difference among all measurements, each against its tolerance.
    outside: average-out
    inside: measure-in
    reference: $inner_ers
    check_points: $check_points
    methods: $methods
    mean_tol: $mean_tol_mm
    all_tol: $all_tol_mm
    dof: [tx, ty, tz, rx, ry, rz]   # a free rigid fit: 3 translations + 3 rotations
    rms_tol: $fit_rms_tol_mm
    max_tol: $fit_max_tol_mm
