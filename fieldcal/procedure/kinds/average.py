"""``average``: the mean of the rounds in the assembly frame, judged on the round tolerance (mm)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from fieldcal.core import chains as ch
from fieldcal.core.tolerance import judge_limit
from fieldcal.core.transforms import Transform
from fieldcal.errors import InputError
from fieldcal.procedure import risk
from fieldcal.procedure.kinds._base import Names, Num, StepModel, StepOutput, round_tol_rule, rounds_of, tol_mm, xyz
from fieldcal.procedure.uncertainty import NotPropagated

KIND = "average"
AUTO_KEYS = ("round_tol",)  # the tolerance may be auto (docs/uncertainty.md)
REFS = {"measure": ("measure", "transfer"), "transforms": ("frame", "locate")}
PANEL = "points"


class AverageStep(StepModel):
    kind: Literal["average"]
    measure: list[str]
    transforms: str
    points: Names
    round_tol: Num


Step = AverageStep


def points_out(step: dict) -> set:
    return set(step["points"])


def check(step: dict, c) -> None:
    c.need(step["points"], step["measure"], "points")


def rule(spec: dict, result: dict) -> tuple:
    return round_tol_rule("max |deviation from the mean of the rounds| per point and axis", spec, result)


def panel_title(values: dict) -> str:
    return "mean of rounds (mm)"


def run(ctx, step) -> StepOutput:
    names = list(step["points"])
    tol, tol_risk = risk.round_tolerance(ctx, step, "round_tol", names, True, tol_mm)
    transforms = [Transform.from_dict(d) for d in ctx.values[step["transforms"]]["transforms"]]
    rounds = rounds_of(ctx, step["measure"])
    if len(transforms) != len(rounds):
        raise InputError(f"{len(transforms)} transforms for {len(rounds)} rounds")
    arr = np.stack([T.apply(xyz(r, names)) for T, r in zip(transforms, rounds)])
    mean = arr.mean(axis=0)
    dev = np.abs(arr - mean).max(axis=0)
    worst_dev = float(dev.max())
    outcome = judge_limit(worst_dev, tol)
    worst_round = np.abs(arr - mean).argmax(axis=0) + 1  # (points, 3): the round furthest from the mean
    bad = [f"{n} {'xyz'[a]} (round {worst_round[i, a]})" for i, n in enumerate(names) for a in range(3)
           if dev[i, a] > tol]
    msg = f"{len(names)} points, mean of {len(rounds)} rounds; max |deviation from mean| {worst_dev:.4f} mm " \
          f"(tolerance {tol:.4g} mm per axis; {risk.words(tol_risk)})" \
        + (f"; over tolerance: {', '.join(bad)}" if bad else "")
    return StepOutput(outcome, msg, {
        "points": dict(zip(names, mean.tolist())),
        "max_dev": dict(zip(names, dev.tolist())),
        "rounds": [dict(zip(names, a.tolist())) for a in arr],
        "round_tol": tol,
        "risk": tol_risk,
        "n_rounds": len(rounds),
        "acceptance": outcome,
    })


def linear(chain, step, values) -> dict:
    """The mean of rounds to first order, checked to reproduce the step's own values."""

    names = list(step["points"])
    tf = chain.step(step["transforms"])
    per_round = [tf["apply"](k, [r[n] for n in names]) for k, r in enumerate(chain.rounds(step["measure"]))]
    pts = dict(zip(names, ch.mean_of_rounds(per_round)))
    for n, q in pts.items():
        if np.abs(q.value - np.asarray(values["points"][n])).max() > 1e-6:
            raise NotPropagated(f"the linearised chain does not reproduce {n} of step {step['id']}")
    return {"points": pts, "per_round": [dict(zip(names, q)) for q in per_round]}
