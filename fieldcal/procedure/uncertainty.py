"""The uncertainty of a published field, through the chain of steps that made it
(docs/uncertainty.md).

The steps of a procedure compute values; this module evaluates the same chain again to first
order (fieldcal.core.chains), step by step from the published field's source back to the
shots, the level readings and the upstream fields, with the instrument model of each station.
Each kind module says how its values go to first order with an optional
``linear(chain, step, values) -> dict`` (docs/step-kinds.md); a kind without it ends the chain
(the field then states no uncertainty, and says why).
It calls the same core functions the steps call (level frame, best fit, mean of rounds), with
the same inputs (the points a decision excluded, the free parameters the recipe states).

An upstream field enters with its stored sensitivities, so two fields that share a source
(the external field, one station's level) stay correlated downstream.
"""

from __future__ import annotations

import numpy as np

from fieldcal.core import chains as ch
from fieldcal.core.instrument import InstrumentModel, is_unknown
from fieldcal.core.network.distributions import chi2_ppf
from fieldcal.procedure import kinds
from fieldcal.procedure.kinds._base import merge_rounds
from fieldcal.procedure.kinds.level import level_of


def instrument_model(campaign, index: int | None = None, station: str | None = None):
    """The instrument model of a campaign, or of one station of its procedure ``index`` (the
    station's ``instrument:`` overrides the campaign's). An UnknownInstrument when the model is
    not shipped and no sigma is stated (then no uncertainty is stated)."""
    man = campaign.manifest
    model = InstrumentModel.from_mapping(man.instrument.mapping(), campaign.where("instrument"))
    if index is None or station is None:
        return model
    data = man.procedures[index].stations.get(station)
    if data is None or data.instrument is None:
        return model
    return model.overridden(data.instrument.mapping(),
                            campaign.where("procedures", index, "stations", station, "instrument"))


# A point's uncertainty is linear in the points (the factored form: a best fit's pose and a
# level frame are shared nodes, docs/uncertainty.md, "Factored form"), at any size. The joint
# statistics (the risk of a tolerance, the method agreement's joint test) read the dense joint
# covariance of all their points and rounds, whose factorisation grows with the cube of the
# points: above this many points they are not stated (and `auto` is refused) rather than run
# for minutes.
MAX_JOINT_POINTS = 60


class NotPropagated(Exception):
    """The chain holds something this module cannot propagate; the message says what, the
    hint (if any) what the user can do instead."""

    def __init__(self, message: str, hint: str | None = None):
        super().__init__(message)
        self.hint = hint


def joint_size(names, what: str) -> None:
    """Raise NotPropagated when a joint statistic over ``names`` is above MAX_JOINT_POINTS."""
    if len(names) > MAX_JOINT_POINTS:
        raise NotPropagated(
            f"{what} reads the joint covariance of its {len(names)} points, stated for at most "
            f"{MAX_JOINT_POINTS} (its cost grows with the cube of the points; each point's own "
            "uncertainty is stated at any size, docs/uncertainty.md)",
            hint="state the tolerances in mm, or use the network-adjustment recipe")


def station_model(ctx, station: str | None):
    """The instrument model of a station of this procedure (None: the campaign's)."""
    return instrument_model(ctx.campaign, ctx.index, station)


class Chain:
    """Linearised values of a procedure's steps, computed on demand and memoised.

    The memo lives on the procedure's context (``ctx.chain_memo``), so the steps of a run
    that need the same chain (a locate's risk, its pose covariance and level check, the
    average after it, each method of a consistency step) build it once. An entry is used
    only while the values and the spec of every step it was built from are the very objects
    the context holds: a step redone, or a decision that reran one, clears the memo.
    """

    def __init__(self, ctx):
        self.ctx = ctx
        memo = getattr(ctx, "chain_memo", None)
        if memo is None:
            memo = {}
            try:
                ctx.chain_memo = memo
            except AttributeError:  # a context that holds no memo: this chain's own
                pass
        seen = memo.get("\0seen", {})
        if any(ctx.values.get(sid) is not v or ctx.steps.get(sid) is not sp for sid, (v, sp) in seen.items()):
            memo.clear()
        memo["\0seen"] = {sid: (v, ctx.steps.get(sid)) for sid, v in ctx.values.items()}
        self.memo = memo

    def step(self, sid: str) -> dict:
        spec = self.ctx.steps.get(sid)
        if spec is None:
            raise NotPropagated(f"step {sid!r} was not run in this session")
        if sid not in self.memo:

            linear = getattr(kinds.kind(spec["kind"]).module, "linear", None)
            if linear is None:
                raise NotPropagated(f"no propagation through a {spec['kind']!r} step ({sid})")
            out = linear(self, spec, self.ctx.values[sid])
            if callable(out.get("apply")):
                out = dict(out, apply=_kept_apply(out["apply"]))
            self.memo[sid] = out
        return self.memo[sid]

    def rounds(self, refs) -> list[dict]:
        refs = refs if isinstance(refs, list) else [refs]
        return merge_rounds([self.step(r)["rounds"] for r in refs])

    def model(self, station: str):
        model = station_model(self.ctx, station)
        if is_unknown(model):
            raise NotPropagated(f"instrument {getattr(model, 'name', None)!r} of station {station} has no known "
                                "uncertainty model (give a shipped model or the sigma_* keys in campaign.yaml)")
        return model


def _kept_apply(apply):
    """A transforms step's ``apply(k, points)`` answering again for the same round and the same
    point objects (a round tolerance's deviations and the average after it carry the same points
    of the same round): kept with the step's chain, holding the points, so an id is never
    another object's."""
    kept = {}

    def again(k, points):
        points = list(points)
        key = (k, tuple(id(q) for q in points))
        hit = kept.get(key)
        if hit is None or any(a is not b for a, b in zip(hit[0], points)):
            hit = kept[key] = (points, list(apply(k, points)))
        return list(hit[1])

    return again


def field_linear(ctx, name: str) -> dict[str, ch.Linear]:
    """A published field's points as Linear quantities from its stored uncertainty; parsed once
    per step of a procedure (the chain's memo; a later step reads the store again)."""
    memo = Chain(ctx).memo
    key = ("\0field", name, len(ctx.values))
    if key not in memo:
        pts, prov = ctx.field_and_provenance(name)
        if pts is None:
            pts = ctx.field(name)  # not published: the context's own error
        unc = (prov or {}).get("uncertainty") or {}
        # "first_order": the factored form (chains.field_to_json); "sensitivities" at the top:
        # the older dense form and an adjustment's per-point form (docs/uncertainty.md)
        stored = unc.get("first_order") or (unc if unc.get("sensitivities") else None)
        if not stored:
            raise NotPropagated(f"field {name!r} states no uncertainty"
                                + (f" ({unc['note']})" if unc.get("note") else ""))
        memo[key] = ch.field_from_json(pts, stored)
    return dict(memo[key])


def published_uncertainty(ctx, source_step: str) -> dict:
    """What a publish step stores: per point its 3x3 covariance (mm^2) and sensitivities, and
    the instrument; or a note saying why no uncertainty is stated."""
    try:
        pts = Chain(ctx).step(source_step).get("points")
        if pts is None:
            raise NotPropagated(f"step {source_step!r} publishes no points with a chain")
    except NotPropagated as exc:
        return {"stated": False, "note": str(exc)}
    out = {"stated": True, "method": "first order (JCGM 100 sec. 5): shots, levels, fields and adjustments",
           "units": "mm^2", "frame": "the field's frame", "points": {}}
    for n, c in zip(pts, ch.covariances(list(pts.values()))):
        out["points"][n] = {"cov": c.tolist(), "sigma": np.sqrt(np.clip(np.diag(c), 0, None)).tolist()}
    # under a key of its own: a fieldcal that reads only the older top-level "sensitivities"
    # then finds no first-order form (the field states no uncertainty to it) instead of
    # misreading this one
    out["first_order"] = ch.field_to_json(pts)
    return out


# what field_linear reads back (the factored form, and the older forms' keys)
FIRST_ORDER_KEYS = ("first_order", "sensitivities", "via", "nodes")


def provenance_copy(prov: dict | None) -> dict | None:
    """A field's provenance as a step's values keep it: its uncertainty without the first-order
    form (FIRST_ORDER_KEYS: the chain reads that from the store), the per-point covariances kept."""
    unc = (prov or {}).get("uncertainty")
    if not isinstance(unc, dict) or not any(k in unc for k in FIRST_ORDER_KEYS):
        return prov
    return {**prov, "uncertainty": {k: v for k, v in unc.items() if k not in FIRST_ORDER_KEYS}}


def from_point_covariances(points: dict, cov: dict, source: str, method: str) -> dict:
    """A field's stored uncertainty from per-point 3x3 covariances (an adjustment's); each point
    is its own source, so correlations between points are not carried downstream."""
    out = {"stated": True, "method": method, "units": "mm^2", "frame": "the field's frame", "points": {},
           "sensitivities": {}, "correlations": "per point only"}
    for n in points:
        q = ch.from_covariance(points[n], cov[n], f"{source}/{n}")
        out["points"][n] = {"cov": q.cov().tolist(), "sigma": q.sigma().tolist()}
        out["sensitivities"][n] = {k: m.tolist() for k, m in q.sens.items()}
    return out


def words(unc: dict) -> str:
    """What a publish step says of its field's uncertainty."""
    if not unc.get("stated"):
        return f"no uncertainty stated: {unc.get('note')}"
    worst_pt, worst = max(((p, max(v["sigma"])) for p, v in unc["points"].items()), key=lambda x: x[1])
    return f"largest standard uncertainty {worst:.4f} mm ({worst_pt}; U = {2 * worst:.4f} mm, k = 2)"


def public(unc: dict | None) -> dict | None:
    """The --json form of a field's uncertainty: {POINT: {cov, sigma}}; None when not stated."""
    if not unc or not unc.get("stated"):
        return None
    return {p: {"cov": v["cov"], "sigma": v["sigma"]} for p, v in unc["points"].items()}





# --------------------------------------------------------------------------- consistency

EN_LIMIT = 1.0          # En <= 1 conforms (U = 2 sigma each side)
EN_RULE = ("En = |difference| / sqrt(U1^2 + U2^2), U = 2 sigma (k = 2) of each side; En <= 1 agrees. "
           "Reported beside the tolerances; the tolerances decide the step")
AGREEMENT_FALSE_FAIL = 0.01  # two methods' fields compared as a whole: 1 % false-fail
LEVEL_FALSE_FAIL = 0.01  # a levelled station's disagreement with a field's vertical: 1 % false-fail


def en(diff, u1, u2) -> list[float]:
    """Normalised error per axis, En = |diff| / sqrt(U1^2 + U2^2), U = 2 sigma (docs/uncertainty.md)."""
    d = np.abs(np.asarray(diff, dtype=float))
    U = 2.0 * np.sqrt(np.asarray(u1, dtype=float) ** 2 + np.asarray(u2, dtype=float) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(U > 0, d / np.where(U > 0, U, 1.0), np.inf).tolist()


def guarded(points: dict, mean_tol: float) -> list[str]:
    """ISO 14253-1 guarded rule on |mean inside - mean outside| per axis, U = 2 u (the
    difference's standard uncertainty with its correlations): conformance when |d| + U <= the
    limit, nonconformance when |d| - U > it, inconclusive between (a warn). Rewrites the points'
    mean outcomes in place; returns the "point axis" labels found inconclusive."""
    inconclusive = []
    for n, row in points.items():
        if "u_diff_correlated" not in row:
            continue
        mean_axes = []
        for a, (d, u) in enumerate(zip(row["abs_mean_diff"], row["u_diff_correlated"])):
            U = 2.0 * u
            decision = "pass" if d + U <= mean_tol else "fail" if d - U > mean_tol else "inconclusive"
            if decision == "inconclusive":
                inconclusive.append(f"{n} {'xyz'[a]}")
            mean_axes.append(decision)
        row["outcome_mean_axes"] = mean_axes
        row["U_mean_diff"] = [2.0 * u for u in row["u_diff_correlated"]]
        axes = []
        for m, x in zip(mean_axes, row["outcome_max_axes"]):
            axes.append("fail" if "fail" in (m, x) else "warn" if m == "inconclusive" else "pass")
        row["outcome_axes"] = axes
        row["outcome"] = "fail" if "fail" in axes else "warn" if "warn" in axes else "pass"
    return inconclusive


def method_agreement(ctx, methods, names) -> dict:
    """The inner-field methods against each other: per pair, point and axis the difference,
    En (U = 2 sigma from each field's stated covariance) and its outcome."""
    fields = {}
    for m in methods:
        prov = ctx.field_provenance("inner/" + m) or {}
        unc = prov.get("uncertainty") or {}
        pts = ctx.field("inner/" + m, required=False)
        if pts is not None:
            fields[m] = (pts, unc.get("points") if unc.get("stated") else None)
    out = {}
    ms = list(fields)
    for a_i, a in enumerate(ms):
        for b in ms[a_i + 1:]:
            (pa, ua), (pb, ub) = fields[a], fields[b]
            rows = {}
            for n in names:
                if n not in pa or n not in pb:
                    continue
                diff = (np.asarray(pb[n]) - np.asarray(pa[n])).tolist()
                row = {"diff": diff}
                if ua and ub and n in ua and n in ub:
                    e = en(diff, ua[n]["sigma"], ub[n]["sigma"])
                    row.update(En=e, outcome="pass" if max(e) <= EN_LIMIT else "fail")
                rows[n] = row
            joint = _joint_difference(ctx, a, b, [n for n in names if n in rows])
            out[f"{b} - {a}"] = {"points": rows, "joint": joint}
    return out


def _chi2_ppf(p: float, dof: int) -> float:
    """The chi-square quantile scipy.stats.chi2.ppf(p, dof), from the standard-library
    quantiles of the network statistics (fieldcal/core/network/distributions.py: one home for
    them). Within 1e-13 relative of scipy's (tests/test_chi2_quantile.py); importing even
    scipy.special cost a fresh `fieldcal run` about 0.17 s of CPU (docs/performance.md)."""
    if not dof > 0:
        return float("nan")  # as chi2.ppf outside its support
    return chi2_ppf(p, dof)


def _joint_difference(ctx, a: str, b: str, names) -> dict:
    """All points of two fields at once: the squared Mahalanobis distance of their differences
    (correlations through shared sources kept) against chi-square at 1 - AGREEMENT_FALSE_FAIL."""
    try:
        joint_size(names, "the joint test of two fields")
        la, lb = field_linear(ctx, "inner/" + a), field_linear(ctx, "inner/" + b)
    except NotPropagated as exc:
        return {"stated": False, "note": str(exc)}
    d = ch.difference(ch.stack([lb[n] for n in names]), ch.stack([la[n] for n in names]))
    C = d.cov()
    d2 = float(d.value @ np.linalg.lstsq(C, d.value, rcond=None)[0])
    dof = int(np.linalg.matrix_rank(C))
    limit = _chi2_ppf(1 - AGREEMENT_FALSE_FAIL, dof)
    return {"stated": True, "d2": d2, "dof": dof, "limit": limit, "false_fail": AGREEMENT_FALSE_FAIL,
            "outcome": "pass" if d2 <= limit else "fail"}


def station_level(ctx, station: str):
    """(up, source) of a station's level reading in this procedure, or None."""
    row = ctx.store.levels(ctx.procedure, station)
    if row is not None:
        return list(row.up), row.source

    data = ctx.campaign.manifest.procedures[ctx.index].stations.get(station)
    return level_of(data) if data is not None else None


def level_check(ctx, station: str, measure_ref, field_name: str, names, free, excl) -> dict | None:
    """A station with a level reading, located on a field by a best fit that did not use the
    level: the angle between its level (carried into the field by the fit) and the field's
    vertical, its uncertainty and the outcome. None when the station has no level reading.

    The tilt vector (the horizontal components of the carried up vector, rad) is averaged
    over the rounds; it fails when its squared Mahalanobis distance exceeds the chi-square
    (2 degrees of freedom) quantile at 1 - LEVEL_FALSE_FAIL; the limit is quoted as an angle.
    """
    lv = station_level(ctx, station)
    if lv is None:
        return None
    up, source = lv
    k2 = _chi2_ppf(1 - LEVEL_FALSE_FAIL, 2)
    names = list(names)
    try:
        chain = Chain(ctx)
        model = chain.model(station)
        up_lin = ch.level(model, up, f"{ctx.procedure}/{station}/level")
        nominal = field_linear(ctx, field_name)
        tilts = [ch.fitted_direction([r[n] for n in names], [nominal[n] for n in names], up_lin, names, free=free,
                                     exclude=excl).part([0, 1]) for r in chain.rounds(measure_ref)]
        t = ch.mean(tilts)
    except NotPropagated as exc:
        return {"station": station, "level_source": source, "stated": False, "note": str(exc), "outcome": "pass"}
    C = t.cov()
    angle = float(np.linalg.norm(t.value))
    u = float(np.sqrt(np.trace(C) / 2))
    d2 = float(t.value @ np.linalg.solve(C, t.value)) if np.linalg.det(C) > 0 else float("inf")
    arcsec = 648000.0 / np.pi
    return {"station": station, "level_source": source, "stated": True, "field": field_name,
            "angle_arcsec": angle * arcsec, "u_arcsec": u * arcsec, "limit_arcsec": np.sqrt(k2) * u * arcsec,
            "d2": d2, "false_fail": LEVEL_FALSE_FAIL, "outcome": "fail" if d2 > k2 else "pass"}


def level_words(lc: dict) -> str:
    if not lc.get("stated"):
        return f"level of {lc['station']} not checked against the field: {lc['note']}"
    word = "FAILS" if lc["outcome"] == "fail" else "agrees"
    return (f"level of {lc['station']} vs the vertical of {lc['field']}: {lc['angle_arcsec']:.1f} arcsec "
            f"(u = {lc['u_arcsec']:.1f} arcsec, limit {lc['limit_arcsec']:.1f} arcsec at "
            f"{100 * lc['false_fail']:g} % false-fail): {word}")


# --------------------------------------------------------------------------- statistics' errors

def round_errors(ctx, step, names, frame: bool = True) -> ch.Linear:
    """The deviations of each round from the mean of rounds (rounds x points x 3, stacked) as
    zero-mean errors: in the frame of the step's transforms (average) or the station's (check)."""
    joint_size(names, "the risk of a round tolerance")
    chain = Chain(ctx)
    rounds = chain.rounds(step["measure"])
    if frame:
        tf = chain.step(step["transforms"])
        per_round = [ch.stack(tf["apply"](k, [r[n] for n in names])) for k, r in enumerate(rounds)]
    else:
        per_round = [ch.stack([r[n] for n in names]) for r in rounds]
    m = ch.mean(per_round)
    return ch.stack([ch.difference(q, m) for q in per_round])


def fit_errors(ctx, rounds_a, nominal_of, names, free, excl, up=None) -> ch.Linear:
    """Best-fit residuals of every round (rounds x points x 3, stacked), to first order."""
    joint_size(names, "the risk of a best fit's tolerances")
    out = []
    for k, r in enumerate(rounds_a):
        nominal = nominal_of(k)
        out.append(ch.fit_residuals([r[n] for n in names], [nominal[n] for n in names], names, up=up, free=free,
                                    exclude=excl))
    return ch.stack(out)


def pose_covariances(ctx, step, names, free, excl) -> dict:
    """Per round the 6x6 covariance of a located station's pose T_field_from_station
    (tx, ty, tz mm; wx, wy, wz rad, small rotations about the field's axes), or a note."""
    try:
        chain = Chain(ctx)
        nominal = field_linear(ctx, step["field"])
        up = chain.step(step["level"])["up"] if step.get("level") else None
        covs = []
        for r in chain.rounds(step["measure"]):
            _, pose = ch.fitted_points([r[n] for n in names], [nominal[n] for n in names], [], names, up=up,
                                       free=free, exclude=excl)
            covs.append(ch.pose_covariance(pose).tolist())
    except NotPropagated as exc:
        return {"stated": False, "note": str(exc)}
    return {"stated": True, "order": ["tx_mm", "ty_mm", "tz_mm", "wx_rad", "wy_rad", "wz_rad"], "per_round": covs}


def locate_errors(ctx, step, names, free, excl) -> ch.Linear:
    chain = Chain(ctx)
    nominal = field_linear(ctx, step["field"])
    up = chain.step(step["level"])["up"] if step.get("level") else None
    return fit_errors(ctx, chain.rounds(step["measure"]), lambda k: nominal, names, free, excl, up)


def transfer_errors(ctx, step, names, free, excl) -> ch.Linear:
    chain = Chain(ctx)
    dst = chain.rounds(step["target"])
    return fit_errors(ctx, chain.rounds(step["source"]), lambda k: dst[k], names, free, excl)
