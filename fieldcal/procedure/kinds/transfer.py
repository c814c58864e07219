"""``transfer``: points of one station carried into another station's frame by a best fit."""

from __future__ import annotations

from typing import Literal

from fieldcal.core import chains as ch
from fieldcal.core.bestfit import fit
from fieldcal.core.tolerance import Tolerance
from fieldcal.errors import InputError
from fieldcal.procedure import risk
from fieldcal.procedure.kinds import _base as kb

KIND = "transfer"
AUTO_KEYS = kb.FIT_AUTO_KEYS
REFS = {"source": ("measure",), "target": ("measure",)}
EXCLUDE = "common"
PANEL = "fits"


class TransferStep(kb.FitStepModel):
    kind: Literal["transfer"]
    source: str
    target: str
    common: kb.Names
    carry: kb.Names


Step = TransferStep


def points_out(step: dict) -> set:
    return set(step["carry"])


def check(step: dict, c) -> None:
    c.need(step["common"], [step["source"]], "common")
    c.need(step["common"], [step["target"]], "common")
    c.need(step["carry"], [step["source"]], "carry")


rule = kb.fit_rule


def run(ctx, step) -> kb.StepOutput:
    src = kb.rounds_of(ctx, step["source"])
    dst = kb.rounds_of(ctx, step["target"])
    if len(src) != len(dst):
        raise InputError(f"{step['source']} has {len(src)} rounds but {step['target']} has {len(dst)}")
    common, carry = list(step["common"]), list(step["carry"])
    excl = kb.excluded(step, common)
    rms_tol, max_tol, tol_risk = risk.fit_tolerance(
        ctx, step, risk.transfer_errors(ctx, step, common, kb.dof_of(step), excl), common, excl, kb.tol_mm)
    tol = Tolerance(rms_tol, max_tol)
    out_rounds, fits, outcomes, ill = [], [], [], None
    for k, (a, b) in enumerate(zip(src, dst), start=1):
        res = fit(common, kb.xyz(a, common), kb.xyz(b, common), tolerance=tol, exclude=excl, free=kb.dof_of(step))
        fits.append(kb.fit_summary(res, k))
        outcomes.append(res.outcome)
        out_rounds.append(dict(zip(carry, res.transform.apply(kb.xyz(a, carry)).tolist())))
        ill = kb.ill_conditioned(res, kb.xyz(b, common), carry, kb.xyz(a, carry) if carry else [], tol, ill)

    return kb.StepOutput(
        kb.worst(*outcomes, *(["warn"] if ill else [])),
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
                                  free=kb.dof_of(step), exclude=excl)
        out.append(dict(zip(carry, pts)))
    return {"rounds": out}
