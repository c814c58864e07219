# Inner field, method 2: two points + level from one station (docs/methods.md §6). A levelled
# tracker inside sees TB1 and TB2 through two openings and builds the assembly frame exactly as
# outside (docs/methods.md §4). Lengths in mm.
name: inner-field-two-point-level
version: 1
title: Inner field, method 2 (two points + level, one station)
description: >
  A levelled station inside that sees both direction points; no second transfer error.
  Publishes `inner/two-point-level`.
parameters:
  inner_ers: {type: points, default: [ERS5, ERS6, ERS7, ERS8]}
  direction_points: {type: points, default: [TB1, TB2]}
  origin: {type: vector3, default: [3000.0, 0.0, 5000.0], unit: mm, description: the same value assigned to M outside}
  rounds: {type: integer, min: 3, default: 3}
  round_tol_mm: {type: length, default: 0.10, unit: mm}
stations:
  IN:
    title: Levelled tracker inside seeing TB1 and TB2
    level: required
    sees: [$direction_points, $inner_ers]
    instruction: >
      Set the tracker up inside where it sees TB1 and TB2 through two openings and all inner
      ERS points; level it.
steps:
  - id: setup-in
    kind: station
    station: IN
    title: Set up the tracker inside
    instruction: Place the tracker inside so that TB1 and TB2 are visible through two openings and every inner ERS point is in view; let it warm up.
  - id: level-in
    kind: level
    station: IN
    title: Level the tracker inside
    instruction: Level the tracker with the electronic level (or enter the two tilt readings); the frame inside must use gravity exactly as outside.
  - id: measure-in
    kind: measure
    station: IN
    title: Measure TB1, TB2 and the inner ERS points
    instruction: Each round, measure TB1 and TB2 through the openings, then the inner ERS points, without moving the tracker.
    points: [$direction_points, $inner_ers]
    rounds: $rounds
  - id: frame-in
    kind: frame
    title: Build the assembly frame from the level and TB1/TB2
    instruction: fieldcal builds the assembly frame from the level and TB1/TB2, with M given the same value as outside.
    level: level-in
    measure: [measure-in]
    direction_points: $direction_points
    origin: $origin
  - id: average-in
    kind: average
    title: Inner ERS nominals (mean of rounds)
    instruction: The inner ERS nominals are the mean of the rounds; each axis must repeat within the round tolerance.
    measure: [measure-in]
    transforms: frame-in
    points: $inner_ers
    round_tol: $round_tol_mm
  - id: publish-inner
    kind: publish
    title: Publish the inner field (method 2)
    instruction: The inner field by method 2 is published for the consistency check.
    field: inner/two-point-level
    source: average-in
