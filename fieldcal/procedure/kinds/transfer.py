"""``transfer``: points of one station carried into another station's frame by a best fit."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fieldcal.core import chains as ch
from fieldcal.core.bestfit import fit
from fieldcal.core.tolerance import Tolerance
from fieldcal.errors import InputError
from fieldcal.procedure import risk
from fieldcal.procedure.kinds._base import (
    ALL_DOF,
    Names,
    Num,
    StepModel,
    StepOutput,
    dof_of,
    excluded,
    fit_rule,
    fit_summary,
    ill_conditioned,
    rounds_of,
    tol_mm,
    worst,
    xyz,
)

KIND = "transfer"
AUTO_KEYS = ("rms_tol", "max_tol")  # the tolerances may be auto (docs/uncertainty.md)
REFS = {"source": ("measure",), "target": ("measure",)}
EXCLUDE = "common"
PANEL = "fits"


class TransferStep(StepModel):
    kind: Literal["transfer"]
    source: str
    target: str
    common: Names
    carry: Names
    dof: Names = Field(default_factory=lambda: list(ALL_DOF))
    rms_tol: Num
    max_tol: Num


Step = TransferStep


def points_out(step: dict) -> set:
    return set(step["carry"])


def check(step: dict, c) -> None:
    c.need(step["common"], [step["source"]], "common")
    c.need(step["common"], [step["target"]], "common")
    c.need(step["carry"], [step["source"]], "carry")


rule = fit_rule


def run(ctx, step) -> StepOutput:
    src = rounds_of(ctx, step["source"])
    dst = rounds_of(ctx, step["target"])
    if len(src) != len(dst):
        raise InputError(f"{step['source']} has {len(src)} rounds but {step['target']} has {len(dst)}")
    common, carry = list(step["common"]), list(step["carry"])
    excl = excluded(step, common)
    rms_tol, max_tol, tol_risk = risk.fit_tolerance(
        ctx, step, risk.transfer_errors(ctx, step, common, dof_of(step), excl), common, excl, tol_mm)
    tol = Tolerance(rms_tol, max_tol)
    out_rounds, fits, outcomes, ill = [], [], [], None
    for k, (a, b) in enumerate(zip(src, dst), start=1):
        res = fit(common, xyz(a, common), xyz(b, common), tolerance=tol, exclude=excl, free=dof_of(step))
        fits.append(fit_summary(res, k))
        outcomes.append(res.outcome)
        out_rounds.append(dict(zip(carry, res.transform.apply(xyz(a, carry)).tolist())))
        ill = ill_conditioned(res, xyz(b, common), carry, xyz(a, carry) if carry else [], tol, ill)

    return StepOutput(
        worst(*outcomes, *(["warn"] if ill else [])),
        f"{step['source']} located in {step['target']} on {', '.join(common)}: RMS max "
        f"{max(f['rms'] for f in fits):.4f} mm; carried {', '.join(carry)}; {tol.rule()}; {risk.words(tol_risk)}"
        + (f"; {ill.text()}" if ill else "")
        + (f"; excluded: {', '.join(excl)}" if excl else ""),
        {"rounds": out_rounds, "fits": fits, "risk": tol_risk, "rms_tol": tol.rms_mm, "max_tol": tol.max_mm,
         **({"excluded": excl} if excl else {})},
    )


def linear(chain, step, values) -> dict:
    """The carried points per round to first order (docs/uncertainty.md)."""

    common, carry = list(step["common"]), list(step["carry"])
    excl = list(values.get("excluded") or ())
    out = []
    for a, b in zip(chain.rounds(step["source"]), chain.rounds(step["target"])):
        pts, _ = ch.fitted_points([a[n] for n in common], [b[n] for n in common], [a[n] for n in carry], common,
                                  free=dof_of(step), exclude=excl)
        out.append(dict(zip(carry, pts)))
    return {"rounds": out}
