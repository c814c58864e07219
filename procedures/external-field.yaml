# External accuracy field (docs/methods.md §5): a levelled tracker outside measures the direction
# points TB1/TB2 and the outer ERS points N rounds. Each round builds the assembly frame from
# the level and TB1/TB2 (docs/methods.md §4) with M = (TB1 + TB2) / 2 assigned the value `origin`;
# the ERS nominal is the mean of the rounds. Lengths in mm.
name: external-field
version: 1
title: External accuracy field (level + TB1/TB2)
description: >
  Builds the ERS reference points outside the structure in the assembly frame. Publishes the
  field `external`, from which any later station is located by best fit.
parameters:
  outer_ers: {type: points, default: [ERS1, ERS2, ERS3, ERS4], description: outer ERS points to calibrate}
  direction_points: {type: points, default: [TB1, TB2], description: the two direction points along the direction of motion}
  origin: {type: vector3, default: [3000.0, 0.0, 5000.0], unit: mm, description: assembly coordinates assigned to M}
  rounds: {type: integer, min: 3, default: 3, description: rounds of measurement (N >= 3)}
  round_tol_mm: {type: length, default: 0.05, unit: mm, description: max |deviation from the mean| per axis of the rounds}
stations:
  OUT:
    title: Levelled tracker outside
    level: required
    sees: [$direction_points, $outer_ers]
    instruction: >
      Set the tracker up outside the structure where it sees both direction points TB1 and
      TB2 and all outer ERS points. Level it with the electronic level (or record the tilt
      readings). Warm up the tracker and check the SMR on the home point.
steps:
  - id: setup-out
    kind: station
    station: OUT
    title: Set up the tracker outside
    instruction: Place and warm up the tracker outside; it must see TB1, TB2 and ERS1-ERS4.
  - id: level-out
    kind: level
    station: OUT
    title: Level the tracker
    instruction: Level the tracker; enter the level reading (levelled, up vector or two tilt angles).
  - id: measure-out
    kind: measure
    station: OUT
    title: Measure TB1, TB2 and the outer ERS points
    points: [$direction_points, $outer_ers]
    rounds: $rounds
    instruction: >
      Measure TB1, TB2 and each outer ERS point once per round; repeat for every round
      without moving the tracker. Export each round (or all rounds in one file).
  - id: frame-out
    kind: frame
    title: Build the assembly frame from the level and TB1/TB2
    instruction: fieldcal builds the assembly frame per round - z = up, x = the horizontal direction TB1 -> TB2, M = (TB1 + TB2)/2 given the value origin.
    level: level-out
    measure: [measure-out]
    direction_points: $direction_points
    origin: $origin
  - id: average-out
    kind: average
    title: Outer ERS nominals (mean of rounds)
    instruction: The outer ERS nominals are the mean of the rounds; each axis must repeat within the round tolerance (seed - 0.05 mm).
    measure: [measure-out]
    transforms: frame-out
    points: $outer_ers
    round_tol: $round_tol_mm
  - id: publish-external
    kind: publish
    title: Publish the external field
    instruction: The external field is published; later stations are located on it by best fit.
    field: external
    source: average-out
