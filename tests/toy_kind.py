"""A step kind that is not shipped: the tests register it to show that a new kind is one module
plus one registry entry (docs/step-kinds.md).

``spacing``: the distance between two points of a measure step, mean of the rounds (mm, station
frame; a distance is frame-free), judged against a nominal length and a tolerance.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from fieldcal.core.tolerance import Tolerance, judge
from fieldcal.procedure.kinds._base import Names, Num, StepModel, StepOutput, rounds_of, tol_mm, xyz

KIND = "spacing"
REFS = {"measure": ("measure",)}


class SpacingStep(StepModel):
    kind: Literal["spacing"]
    measure: str
    between: Names
    nominal: Num
    tol: Num


Step = SpacingStep


def check(step: dict, c) -> None:
    if len(step["between"]) != 2:
        c.fail("between", "expected two points")
    c.need(step["between"], [step["measure"]], "between")


def rule(spec: dict, result: dict) -> tuple:
    return ("|distance - nominal|", result.get("tol"), None, f"<= {result.get('tol')} mm passes")


def run(ctx, step) -> StepOutput:
    a, b = step["between"]
    tol = tol_mm(step["tol"])
    per_round = [float(np.linalg.norm(np.subtract(*xyz(r, [a, b])))) for r in rounds_of(ctx, step["measure"])]
    d = float(np.mean(per_round))
    err = abs(d - float(step["nominal"]))
    outcome = judge(Tolerance(max_mm=tol), max_abs=err)
    return StepOutput(outcome, f"{a}-{b} {d:.4f} mm, nominal {float(step['nominal']):g} mm",
                      {"distance_mm": d, "rounds_mm": per_round, "tol": tol})
