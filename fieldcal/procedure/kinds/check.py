"""``check``: repeatability of the rounds of a measure (or transfer) step, station frame, mm."""

from __future__ import annotations

from typing import Literal

import numpy as np

from fieldcal.core.tolerance import judge_limit
from fieldcal.procedure import risk
from fieldcal.procedure.kinds._base import Num, StepModel, StepOutput, round_tol_rule, rounds_of, tol_mm, xyz

KIND = "check"
AUTO_KEYS = ("tol",)  # the tolerance may be auto (docs/uncertainty.md)
REFS = {"measure": ("measure", "transfer")}


class CheckStep(StepModel):
    kind: Literal["check"]
    measure: str
    tol: Num


Step = CheckStep


def rule(spec: dict, result: dict) -> tuple:
    return round_tol_rule("repeatability of the rounds per point and axis", spec, result)


def run(ctx, step) -> StepOutput:
    rounds = rounds_of(ctx, step["measure"])
    names = sorted(set.intersection(*(set(r) for r in rounds)))
    tol, tol_risk = risk.round_tolerance(ctx, step, "tol", names, False, tol_mm)
    arr = np.stack([xyz(r, names) for r in rounds])
    dev = np.abs(arr - arr.mean(axis=0)).max(axis=0)
    worst_dev = float(dev.max()) if dev.size else 0.0
    outcome = judge_limit(worst_dev, tol)
    return StepOutput(outcome, f"round repeatability {worst_dev:.4f} mm (tolerance {tol:.4g} mm; "
                      f"{risk.words(tol_risk)})",
                      {"max_dev": dict(zip(names, dev.tolist())), "tol": tol, "risk": tol_risk})
