"""``consistency``: the inside/outside consistency of the inner fields (docs/methods.md §7)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from fieldcal.core.bestfit import fit
from fieldcal.core.tolerance import Tolerance
from fieldcal.procedure import risk
from fieldcal.procedure import uncertainty as uq
from fieldcal.procedure.kinds import _base as kb

KIND = "consistency"
REFS = {"outside": ("average",), "inside": ("measure",)}
EXCLUDE = "reference"
PANEL = "consistency"
FIELD_PREFIX = "inner/"
AUTO_KEYS = ("mean_tol", "all_tol", *kb.FIT_AUTO_KEYS)  # each may be auto (docs/uncertainty.md)


class ConsistencyStep(kb.FitStepModel):
    kind: Literal["consistency"]
    outside: str
    inside: str
    reference: kb.Names
    check_points: kb.Names
    methods: kb.Names = "$methods"
    mean_tol: kb.Num
    all_tol: kb.Num


Step = ConsistencyStep


def check(step: dict, c) -> None:
    c.need(step["reference"], [step["inside"]], "reference")
    c.need(step["check_points"], [step["inside"]], "check_points")
    c.need(step["check_points"], [step["outside"]], "check_points")


def fields_read(step: dict) -> list[str]:
    return [FIELD_PREFIX + m for m in step["methods"]]


def rule(spec: dict, result: dict) -> tuple:
    return ("inside vs outside per check point and axis: |mean difference| and the largest mutual difference",
            kb.as_float(result.get("mean_tol", spec.get("mean_tol"))),
            kb.as_float(result.get("all_tol", spec.get("all_tol"))), result.get("rule", ""))


def run_json(values: dict) -> dict:
    """The --json ``consistency`` entry of a run: per method, point: the differences and outcome."""
    out = {}
    for m, res in values.get("methods", {}).items():
        out[m] = {p: {k: v[k] for k in ("mean_diff", "abs_mean_diff", "max_diff", "mean_out", "mean_in",
                                         "outcome_axes", "outcome", "En", "u_in", "u_out", "outcome_en_axes")
                      if k in v} for p, v in res["points"].items()}
    return out


def compare(outside_rounds, inside_rounds, names, mean_tol: float, all_tol: float) -> dict:
    """Per point and axis: signed and absolute difference of the means (inside - outside), and
    the largest absolute difference among all 2N individual measurements, with pass/fail.

    outside_rounds, inside_rounds : lists of {point: [x, y, z]} in the assembly frame, mm
    """
    if not names:
        return {}
    # all points at once, (rounds, points, 3): the same elementwise arithmetic as one point at
    # a time (means over the rounds axis), without a numpy call per point
    o = np.array([[r[n] for n in names] for r in outside_rounds], dtype=float)
    i = np.array([[r[n] for n in names] for r in inside_rounds], dtype=float)
    mean_o, mean_i = o.mean(axis=0), i.mean(axis=0)
    mean_diff = mean_i - mean_o
    both = np.concatenate([o, i])
    max_diff = both.max(axis=0) - both.min(axis=0)  # largest |difference| among the 2N values
    cols = {"mean_out": mean_o.tolist(), "mean_in": mean_i.tolist(),
            "max_dev_out": np.abs(o - mean_o).max(axis=0).tolist(),  # seed table 5
            "max_dev_in": np.abs(i - mean_i).max(axis=0).tolist(),  # seed table 6
            "mean_diff": mean_diff.tolist(), "abs_mean_diff": np.abs(mean_diff).tolist(),
            "max_diff": max_diff.tolist()}
    mean_ok, max_ok = (np.abs(mean_diff) <= mean_tol).tolist(), (max_diff <= all_tol).tolist()
    out = {}
    for k, n in enumerate(names):
        mean_axes = ["pass" if ok else "fail" for ok in mean_ok[k]]
        max_axes = ["pass" if ok else "fail" for ok in max_ok[k]]
        axes = ["pass" if a == b == "pass" else "fail" for a, b in zip(mean_axes, max_axes)]
        out[n] = {
            "mean_out": cols["mean_out"][k],
            "mean_in": cols["mean_in"][k],
            "max_dev_out": cols["max_dev_out"][k],
            "max_dev_in": cols["max_dev_in"][k],
            "mean_diff": cols["mean_diff"][k],
            "abs_mean_diff": cols["abs_mean_diff"][k],
            "max_diff": cols["max_diff"][k],
            "outcome_axes": axes,
            "outcome_mean_axes": mean_axes,  # |mean difference| <= mean_tol, per axis
            "outcome_max_axes": max_axes,  # largest difference among all 2N <= all_tol, per axis
            "outcome": "pass" if all(a == "pass" for a in axes) else "fail",
        }
    return out


def run(ctx, step) -> kb.StepOutput:
    ref, checks = list(step["reference"]), list(step["check_points"])
    outside = ctx.values[step["outside"]]["rounds"]
    inside = kb.rounds_of(ctx, step["inside"])
    methods, skipped, outcomes, parts, limits = {}, [], [], [], {}
    excl = kb.excluded(step, ref)
    present = [m for m in step["methods"] if ctx.field(FIELD_PREFIX + m, required=False) is not None]
    # the step's auto decisions (per method: the means, the inside fit) share its false-fail
    # probability, so that the whole step states p (docs/uncertainty.md, section 4)
    share = len(present) * (any(risk.is_auto(step[k]) for k in ("mean_tol", "all_tol"))
                            + any(risk.is_auto(step[k]) for k in ("rms_tol", "max_tol")))
    for m in step["methods"]:
        name = FIELD_PREFIX + m
        field = ctx.field(name, required=False)
        if field is None:
            skipped.append(m)
            continue
        # the limits first: a limit may be auto, from this method's field and geometry
        en = risk.consistency_en(ctx, step, m, ref, checks, kb.dof_of(step), excl)
        mean_tol, all_tol, c_risk = risk.consistency_tolerance(ctx, step, m, en, kb.tol_mm, share)
        en.pop("errors", None)
        en["risk"] = c_risk
        rms_tol, max_tol, fit_risk = risk.fit_tolerance(
            ctx, step, risk.inside_fit_errors(ctx, step, m, ref, kb.dof_of(step), excl), ref, excl, kb.tol_mm,
            share)
        fit_tol = Tolerance(rms_tol, max_tol)
        limits[m] = (mean_tol, all_tol)
        fits, in_rounds, fit_outcomes = [], [], []
        nominal = kb.xyz(field, ref)
        for k, r in enumerate(inside, start=1):
            res = fit(ref, kb.xyz(r, ref), nominal, tolerance=fit_tol, exclude=excl, free=kb.dof_of(step))
            fits.append(kb.fit_summary(res, k))
            fit_outcomes.append(res.outcome)
            in_rounds.append(dict(zip(checks, res.transform.apply(kb.xyz(r, checks)).tolist())))
        points = compare(outside, in_rounds, checks, mean_tol, all_tol)
        for p, row in (en.get("points") or {}).items():
            points[p].update(row)
        rule_in_force = ctx.campaign.manifest.decision_rule
        inconclusive = uq.guarded(points, mean_tol) if rule_in_force == "guarded" and en.get("stated") else []
        lc = uq.level_check(ctx, ctx.values[step["inside"]]["station"], step["inside"], name, ref,
                            kb.dof_of(step), excl)
        if lc:
            fit_outcomes.append(lc["outcome"])
        m_out = kb.worst(*(p["outcome"] for p in points.values()), *fit_outcomes)
        outcomes.append(m_out)
        worst_mean = max(max(p["abs_mean_diff"]) for p in points.values())
        worst_all = max(max(p["max_diff"]) for p in points.values())
        parts.append(f"{m}: means within {worst_mean:.3f} mm, all within {worst_all:.3f} mm ({m_out})"
                     + (f", largest En {max(max(p['En']) for p in en['points'].values()):.2f}" if en.get("stated")
                        else "")
                     + f"; mean_tol and all_tol: {risk.words(c_risk)}"
                     + f"; inside fit (rms_tol {rms_tol:g} mm, max_tol {max_tol:g} mm): {risk.words(fit_risk)}"
                     + (f"; {uq.level_words(lc)}" if lc else "")
                     + (f"; guarded rule: inconclusive at {', '.join(inconclusive)}" if inconclusive else ""))
        methods[m] = {"points": points, "fits": fits, "outcome": m_out, "field": name,
                      "uncertainty": {k: v for k, v in en.items() if k != "points"},
                      "mean_tol": mean_tol, "all_tol": all_tol, "fit_risk": fit_risk,
                      "rms_tol": rms_tol, "max_tol": max_tol,
                      **({"level_check": lc} if lc else {}),
                      "field_provenance": uq.provenance_copy(ctx.field_provenance(name)),
                      "inside_rounds": in_rounds}
    mean_tol, all_tol = _shown_limits(step, limits)
    rule = (f"per point and axis: |mean inside - mean outside| <= {_g(mean_tol)} mm and the largest difference "
            f"among all {2 * len(inside)} measurements <= {_g(all_tol)} mm passes; otherwise fails")
    if ctx.campaign.manifest.decision_rule == "guarded":
        rule += ("; decision rule guarded (ISO 14253-1): the mean difference conforms when |d| + U <= "
                 f"{_g(mean_tol)} mm, does not when |d| - U > {_g(mean_tol)} mm, else inconclusive (warn); U = 2 u")
    else:
        rule += "; decision rule simple (ISO 14253-1 without a guard band)"
    if skipped:
        parts.append(f"skipped (field not published): {', '.join(skipped)}")
    outcome = kb.worst(*outcomes) if outcomes else "fail"
    if skipped and outcome == "pass":
        outcome = "warn"
    if excl:
        parts.append(f"excluded from the fits: {', '.join(excl)}")
    agreement = uq.method_agreement(ctx, [m for m in step["methods"] if m not in skipped], ref)
    disagree = [f"{pair} (d2 {r['joint']['d2']:.1f} > {r['joint']['limit']:.1f})" for pair, r in agreement.items()
                if r["joint"].get("outcome") == "fail"]
    if any(r["joint"].get("stated") for r in agreement.values()):
        parts.append("the inner-field methods agree within their uncertainty (1 % false-fail)" if not disagree
                     else "the inner-field methods disagree beyond their uncertainty: " + ", ".join(disagree))
    return kb.StepOutput(outcome, "; ".join(parts) or "no inner field published",
                         {"methods": methods, "skipped": skipped, "rule": rule, "mean_tol": mean_tol,
                          "all_tol": all_tol, "method_agreement": agreement, "en_rule": uq.EN_RULE,
                          **({"excluded": excl} if excl else {})})


def _shown_limits(step: dict, limits: dict) -> tuple:
    """The step's mean_tol and all_tol as one number each (as given, or auto's when every method
    got the same), else None: then each method's own limits are in its values and the rule."""
    out = []
    for i, key in enumerate(("mean_tol", "all_tol")):
        got = {v[i] for v in limits.values()}
        out.append(kb.tol_mm(step[key]) if not risk.is_auto(step[key]) else got.pop() if len(got) == 1 else None)
    return tuple(out)


def _g(v) -> str:
    return f"{v:g}" if v is not None else "auto (per method: see each method's limits)"
