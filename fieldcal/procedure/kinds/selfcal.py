"""``selfcal``: station coordinates (3-2-1 datum) with covariance from a distance table."""

from __future__ import annotations

from typing import Literal

import numpy as np

from fieldcal.core import chains as ch
from fieldcal.core import layout as lay
from fieldcal.core.selfcal import NO_REDUNDANCY, calibrate, residual_covariance
from fieldcal.core.selfcal_run import self_calibrate
from fieldcal.core.tolerance import judge_limit
from fieldcal.errors import InputError
from fieldcal.procedure import risk
from fieldcal.procedure.kinds._base import Names, Num, StepModel, StepOutput, tol_mm
from fieldcal.procedure.uncertainty import NotPropagated

KIND = "selfcal"
AUTO_KEYS = ("residual_tol",)  # the tolerance may be auto (docs/uncertainty.md)
REFS = {"distances": ("distances",)}
PANEL = "points"


class SelfCalStep(StepModel):
    kind: Literal["selfcal"]
    distances: str
    stations: Names
    sigma_d: Num
    residual_tol: Num


Step = SelfCalStep


def panel_title(values: dict) -> str:
    return "station coordinates, datum 3-2-1 (mm)"


def run(ctx, step) -> StepOutput:
    """Self-calibration (docs/methods.md §8) with acceptance on the distance residuals."""
    sigma_d = tol_mm(step["sigma_d"])
    if not risk.is_auto(step["residual_tol"]):
        tol_mm(step["residual_tol"])  # a bad number is bad input before the calibration
    records = [tuple(r) for r in ctx.values[step["distances"]]["records"]]
    order = list(step["stations"])
    present = {str(r[0]).strip() for r in records} | {str(r[1]).strip() for r in records}
    unknown = sorted(present - set(order))
    if unknown:
        raise InputError(f"distances name stations not in the recipe's stations: {', '.join(unknown)}",
                         hint=f"stations: {', '.join(order)}")
    run = self_calibrate(records, sigma_d=sigma_d, propagation="both", order=order)
    res, summaries = run.result, run.summaries
    # the distances' own sigmas are the model: an honest table's residuals have this covariance
    tol, tol_risk = risk.residual_tolerance(ctx, step, "residual_tol", residual_covariance(res), tol_mm)
    worst_res = float(np.abs(res.residuals).max()) if res.residuals.size else 0.0
    outcome = judge_limit(worst_res, tol)
    if res.dof == 0 and outcome == "pass":
        outcome = "warn"  # the residual test cannot fail (core.selfcal.NO_REDUNDANCY)
    points = {n: res.coordinates[k].tolist() for k, n in enumerate(res.names)}
    sig = {m: {n: s.sigma[k].tolist() for k, n in enumerate(res.names)} for m, s in summaries.items()}
    vsum = {m: s.variance_sum for m, s in summaries.items()}
    msg = (f"{len(res.names)} stations by {res.method}, dof {res.dof}; largest |residual| {worst_res:.4f} mm "
           f"(tolerance {tol:.4g} mm; {risk.words(tol_risk)}); sigma_m^2 rigorous {vsum['rigorous']:.3g} mm^2")
    if res.dof == 0:

        msg += f"; {NO_REDUNDANCY} (measure more distances, or a fifth station)"
    if "sequential" in vsum and vsum["rigorous"] > 0:
        diff = abs(vsum["sequential"] - vsum["rigorous"]) / vsum["rigorous"]
        if diff > 0.05:
            msg += f"; sequential propagation differs from rigorous by {100 * diff:.0f} % (rigorous is used)"
    verdict = layout_verdict(res, sigma_d)
    return StepOutput(outcome, msg, {
        "layout_verdict": verdict,
        "points": points,
        "sigma": sig,
        "variance_sum": vsum,
        "inner_constraint_trace": res.inner_trace,
        "residuals": run.residuals,  # labelled as selfcal --json
        "method": res.method,
        "dof": res.dof,
        "s0": res.s0,
        "residual_tol": tol,
        "risk": tol_risk,
        "sigma_d": sigma_d,
        "acceptance": outcome,
        "provenance_extra": {"covariance_mm2": res.covariance.tolist(), "datum": "3-2-1",
                             "propagation": "rigorous", "stations_order": list(res.names)},
    })


def layout_verdict(res, sigma_d: float) -> dict:
    """How the calibrated layout compares with the paper's standard layouts of the same size.

    Criterion: the rigorous variance sum sigma_m^2 (paper eq. 8, 3-2-1 datum) and the
    inner-constraint trace, all for the same sigma_d. Only for 4 stations (the paper's case).
    """
    if len(res.names) != 4:
        return {"available": False, "reason": "the standard layouts have 4 stations; this network has "
                f"{len(res.names)}"}
    x = res.coordinates
    edges = [float(np.linalg.norm(x[a] - x[b])) for a in range(4) for b in range(a + 1, 4)]
    edge = float(np.mean(edges))

    def crit(layout):
        r = calibrate(lay.observations_for(layout, sigma_d))
        return {"variance_sum_mm2": r.variance_sum, "inner_trace_mm2": r.inner_trace}

    this = crit(lay.Layout("this", tuple(res.names), x))
    others = {"regular-tetrahedron": crit(lay.standard_layout("regular-tetrahedron", edge=edge)),
              "tri-rectangular": crit(lay.standard_layout("tri-rectangular", edge=edge))}
    best = min(others, key=lambda k: others[k]["inner_trace_mm2"])
    ratio = this["inner_trace_mm2"] / others[best]["inner_trace_mm2"]
    text = (f"mean edge {edge:.0f} mm: inner-constraint trace {this['inner_trace_mm2']:.3g} mm^2, "
            f"{'%.0f %% above' % (100 * (ratio - 1)) if ratio > 1 else '%.0f %% below' % (100 * (1 - ratio))} "
            f"the {best} of the same mean edge ({others[best]['inner_trace_mm2']:.3g} mm^2)")
    return {"available": True, "mean_edge_mm": edge, "this": this, "standard": others, "best_standard": best,
            "ratio_to_best": ratio, "text": text, "criterion": f"rigorous, sigma_d = {sigma_d:g} mm"}


def linear(chain, step, values) -> dict:
    """The station coordinates with the adjustment's rigorous covariance (3-2-1 datum)."""

    extra = values.get("provenance_extra") or {}
    names, cov = extra.get("stations_order"), extra.get("covariance_mm2")
    if not names or cov is None:
        raise NotPropagated("the self-calibration gave no covariance")
    val = np.concatenate([np.asarray(values["points"][n], dtype=float) for n in names])
    q = ch.from_covariance(val, cov, f"{chain.ctx.procedure}/{step['id']}")
    return {"points": dict(zip(names, ch.split(q)))}
