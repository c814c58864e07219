"""``frame``: T_assembly_from_station per round, from the level and two direction points."""

from __future__ import annotations

from typing import Literal, Union

import numpy as np

from fieldcal.core import chains as ch
from fieldcal.core.frames import frame_from_level_and_points
from fieldcal.procedure.kinds._base import Names, StepModel, StepOutput, rounds_of

KIND = "frame"
REFS = {"level": ("level",), "measure": ("measure", "transfer")}


class FrameStep(StepModel):
    kind: Literal["frame"]
    level: str
    measure: list[str]
    direction_points: Names = "$direction_points"
    origin: Union[list[float], str] = "$origin"


Step = FrameStep


def check(step: dict, c) -> None:
    if len(step["direction_points"]) != 2:
        c.fail("direction_points", "expected two points (TB1, TB2)")
    c.need(step["direction_points"], step["measure"], "direction_points")


def run(ctx, step) -> StepOutput:
    up = ctx.values[step["level"]]["up"]
    tb1, tb2 = step["direction_points"]
    origin = [float(v) for v in step["origin"]]
    transforms, baselines = [], []
    for r in rounds_of(ctx, step["measure"]):
        fr = frame_from_level_and_points(up, r[tb1], r[tb2], origin)
        transforms.append(fr.transform.to_dict())
        baselines.append(fr.baseline_mm)
    return StepOutput(
        "pass",
        f"frame from level + {tb1}/{tb2}: baseline {np.mean(baselines):.1f} mm, M = {origin}",
        {"transforms": transforms, "baseline_mm": baselines, "origin": origin, "kind": "level+two-points"},
    )


def linear(chain, step, values) -> dict:
    """Per round, points carried into the level frame to first order (docs/uncertainty.md)."""

    up = chain.step(step["level"])["up"]
    tb1, tb2 = step["direction_points"]
    origin = [float(v) for v in step["origin"]]
    rounds = chain.rounds(step["measure"])

    def apply(k, points):
        return ch.level_frame_points(up, rounds[k][tb1], rounds[k][tb2], points, origin)

    return {"apply": apply, "n": len(rounds)}
