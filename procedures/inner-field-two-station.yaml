# Inner field, method 3: two points + level from two chained stations (docs/methods.md §6).
# Station A measures the inner ERS points and TB1; levelled station B measures the inner ERS
# points and TB2. A is located in B by best fit on the inner ERS points, TB1 is carried into B,
# then the frame is built at B as in method 2. Lengths in mm.
name: inner-field-two-station
version: 1
title: Inner field, method 3 (two points + level, two stations)
description: >
  For a single opening, or when no station sees both TB1 and TB2. Two transfers, so larger
  errors. Publishes `inner/two-station`.
parameters:
  inner_ers: {type: points, default: [ERS5, ERS6, ERS7, ERS8]}
  direction_points: {type: points, default: [TB1, TB2]}
  origin: {type: vector3, default: [3000.0, 0.0, 5000.0], unit: mm}
  rounds: {type: integer, min: 3, default: 3}
  fit_rms_tol_mm: {type: length, default: 0.05, unit: mm, description: RMS of the A-in-B best fit}
  fit_max_tol_mm: {type: length, default: 0.10, unit: mm}
  round_tol_mm: {type: length, default: 0.10, unit: mm}
stations:
  A:
    title: Tracker inside seeing TB1
    level: none
    sees: [$inner_ers, "$direction_points[0]"]
    instruction: Set the tracker up inside where it sees TB1 and all inner ERS points.
  B:
    title: Levelled tracker inside seeing TB2
    level: required
    sees: [$inner_ers, "$direction_points[1]"]
    instruction: Set the tracker up inside where it sees TB2 and all inner ERS points; level it.
steps:
  - id: setup-a
    kind: station
    station: A
    title: Set up station A
    instruction: Place station A inside where it sees TB1 through the opening and all inner ERS points.
  - id: measure-a
    kind: measure
    station: A
    title: Measure the inner ERS points and TB1 from A
    instruction: Each round, measure the inner ERS points and TB1 from station A.
    points: [$inner_ers, "$direction_points[0]"]
    rounds: $rounds
  - id: setup-b
    kind: station
    station: B
    title: Set up station B
    instruction: Move to station B inside where it sees TB2 and all inner ERS points.
  - id: level-b
    kind: level
    station: B
    title: Level station B
    instruction: Level station B (electronic level, up vector or two tilt readings).
  - id: measure-b
    kind: measure
    station: B
    title: Measure the inner ERS points and TB2 from B
    instruction: Each round, measure the inner ERS points and TB2 from station B.
    points: [$inner_ers, "$direction_points[1]"]
    rounds: $rounds
  - id: transfer-a-to-b
    kind: transfer
    title: Locate A in B on the inner ERS points and carry TB1 into B
    instruction: fieldcal locates A in B by best fit on the inner ERS points both stations measured and carries TB1 into B; the fit must meet its RMS and max tolerances.
    source: measure-a
    target: measure-b
    common: $inner_ers
    carry: ["$direction_points[0]"]
    dof: [tx, ty, tz, rx, ry, rz]   # a free rigid fit: 3 translations + 3 rotations
    rms_tol: $fit_rms_tol_mm
    max_tol: $fit_max_tol_mm
  - id: frame-b
    kind: frame
    title: Build the assembly frame at B from the level, TB1 (carried) and TB2
    instruction: fieldcal builds the assembly frame at B from its level, the carried TB1 and TB2, with M as outside.
    level: level-b
    measure: [transfer-a-to-b, measure-b]
    direction_points: $direction_points
    origin: $origin
  - id: average-b
    kind: average
    title: Inner ERS nominals (mean of rounds)
    instruction: The inner ERS nominals are the mean of the rounds; each axis must repeat within the round tolerance.
    measure: [measure-b]
    transforms: frame-b
    points: $inner_ers
    round_tol: $round_tol_mm
  - id: publish-inner
    kind: publish
    title: Publish the inner field (method 3)
    instruction: The inner field by method 3 is published for the consistency check.
    field: inner/two-station
    source: average-b
