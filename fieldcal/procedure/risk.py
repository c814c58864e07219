"""Decisions that state their risk (docs/uncertainty.md §4).

For a tolerance on a statistic of zero-mean errors (the deviations of rounds from their mean,
the residuals of a best fit, the difference inside minus outside), the instrument model gives
the statistic's distribution for an honest campaign of this geometry: the errors are Gaussian
to first order with the covariance of the chain (fieldcal.core.chains). The statistic (a
maximum, an RMS) is not linear; its exceedance probability is computed by
fieldcal.core.exceedance (a conditional estimator of the union of linear events, or
directional simulation with the radial part exact), seeded from the covariance so that the
same geometry gives the same answer and a rerun says the same.

- the false-fail probability of a numeric tolerance: P(statistic > limit);
- ``auto``: the limit with P(statistic > limit) = p, p the stated false-fail probability of
  the step (default 1 %); a step with two limits and both auto scales each one's own (1 - p)
  quantile by a common factor so that the step as a whole fails with p;
- the campaign's overall false-fail risk: 1 - prod(1 - p_i) over its tolerances (the steps
  treated as independent, which they nearly are: each has its own shots).
"""

from __future__ import annotations

import re
from collections import OrderedDict

import numpy as np

from fieldcal.core import chains as ch
from fieldcal.core import exceedance as ex
from fieldcal.errors import InputError
from fieldcal.procedure import uncertainty as uq

DEFAULT_FALSE_FAIL = 0.01
WARN_RISK = 0.05
_AUTO = re.compile(r"^\s*auto\s*(?:\(?\s*([0-9]*\.?[0-9]+)\s*%\s*\)?)?\s*$", re.IGNORECASE)
METHOD = {"union": "conditional Monte Carlo of the union of linear events (ALOE), first-order model",
          "radial": "directional simulation, radial part exact (chi distribution), first-order model"}


def is_auto(value) -> bool:
    return isinstance(value, str) and _AUTO.match(value) is not None


def auto_false_fail(value) -> float:
    """The false-fail probability of ``auto`` (1 %) or ``auto 0.5%``."""
    m = _AUTO.match(value)
    if m is None:
        raise InputError(f"expected a tolerance in mm or auto [P %], got {value!r}")
    p = DEFAULT_FALSE_FAIL if m.group(1) is None else float(m.group(1)) / 100.0
    if not 0 < p < 0.5:
        raise InputError(f"auto {100 * p:g} %: the false-fail probability must be between 0 and 50 %")
    return p


# ---------------------------------------------------------------------------- estimators

_CACHE: OrderedDict = OrderedDict()  # (statistic, covariance digest) -> estimator, per process
_CACHE_MAX = 64


def _cached(key, build):
    hit = _CACHE.get(key)
    if hit is None:
        hit = build()
        _CACHE[key] = hit
        if len(_CACHE) > _CACHE_MAX:
            _CACHE.popitem(last=False)
    return hit


def _memo(est, limits, compute):
    """An estimator's answer for these limits, kept with it (the same limits, the same bits)."""
    memo = est.__dict__.setdefault("memo", {})
    key = tuple(float(x) for x in limits)
    if key not in memo:
        if len(memo) > 256:
            memo.clear()
        memo[key] = compute()
    return memo[key]


class _Linear:
    """A step whose statistics are largest |w . y| over groups of rows w (one group per limit)."""

    kind = "union"

    def __init__(self, cov, rows, groups: np.ndarray):
        L = ex.factor(cov)
        self.union = ex.Union(rows @ L, ex.seed_of(cov, rows, "union"))
        self.groups = groups
        self.sigma = float(np.sqrt(max(np.diag(cov).max(), 0.0))) if len(cov) else 0.0

    def p(self, limits) -> tuple[float, float]:
        return _memo(self, limits, lambda: self.union.p(np.asarray(limits, dtype=float)[self.groups]))

    def bracket(self, scale, fixed, p: float):
        """(lo, hi) of the factor lam with P = p, limit i being ``lam * scale[i]`` (scale > 0)
        or ``fixed[i]``: from the events' exact probabilities (fieldcal.core.exceedance.Union)."""
        return self.union.bracket(np.asarray(scale, dtype=float)[self.groups],
                                  np.asarray(fixed, dtype=float)[self.groups], p)


class _Fit:
    """A best fit's largest RMS over its rounds and largest residual norm (limits rms, max)."""

    kind = "radial"

    def __init__(self, cov, rounds: int, used: np.ndarray):
        npts, n_used = len(used), int(np.count_nonzero(used))
        cols = (np.arange(rounds)[:, None] * npts + np.flatnonzero(used)[None, :]).ravel()  # the used points

        def stats(y):
            v = (y * y).reshape(len(y), rounds * npts, 3)
            sq = (v[:, :, 0] + v[:, :, 1] + v[:, :, 2])[:, cols]  # squared residual norms, rounds x used
            return np.sqrt(sq.reshape(len(y), rounds, n_used).mean(axis=2).max(axis=1)), np.sqrt(sq.max(axis=1))

        self.radial = ex.Radial(ex.factor(cov), stats, ex.seed_of(cov, used, rounds, "fit"))
        self.sigma = float(np.sqrt(max(np.diag(cov).max(), 0.0))) if len(cov) else 0.0

    def p(self, limits) -> tuple[float, float]:
        return _memo(self, limits, lambda: self.radial.p(limits))


def _max_abs(cov) -> _Linear:
    k = len(cov)
    return _cached(("max_abs", ex.digest_of(cov)), lambda: _Linear(cov, np.eye(k), np.zeros(k, dtype=int)))


def _fit(cov, rounds: int, used) -> _Fit:
    used = np.asarray(used, dtype=bool)
    return _cached(("fit", ex.digest_of(cov, used, rounds)), lambda: _Fit(cov, rounds, used))


def _consistency(cov, n_checks: int, n_values: int) -> _Linear:
    """|mean difference| per check point and axis (the first 3 n_checks rows, limit 0) and the
    difference between every two of the n_values values per point and axis (limit 1)."""

    def build():
        k = 3 * n_checks
        a, b = np.triu_indices(n_values, 1)  # every pair a < b, in order
        m = k * len(a)
        rows = np.zeros((k + m, len(cov)))
        rows[np.arange(k), np.arange(k)] = 1.0
        c = np.repeat(np.arange(k), len(a))  # per point-axis c its pairs; value v of c sits at k + v k + c
        rows[k + np.arange(m), k + np.tile(a, k) * k + c] = 1.0
        rows[k + np.arange(m), k + np.tile(b, k) * k + c] = -1.0
        return _Linear(cov, rows, np.r_[np.zeros(k, dtype=int), np.ones(len(rows) - k, dtype=int)])

    return _cached(("consistency", ex.digest_of(cov), n_checks, n_values), build)


def limits_for(est, fixed: list, p: float, names: list[str]) -> list[float]:
    """The limits of a step: ``fixed[i]`` where a number, else solved so that the step fails
    with probability p. One auto limit: P(any statistic over its limit) = p with the others as
    given. Several: each auto limit is its statistic's own (1 - p) quantile times a common
    factor, found so that the step as a whole fails with p."""

    auto = [i for i, f in enumerate(fixed) if f is None]
    if not auto:
        return list(fixed)
    inf = float("inf")
    rest = [inf if f is None else f for f in fixed]
    p_rest = est.p(rest)[0]
    if p_rest >= p:
        given = ", ".join(f"{names[i]} = {fixed[i]:g} mm" for i in range(len(fixed)) if fixed[i] is not None)
        raise InputError(f"auto {100 * p:g} %: {given} alone fails {100 * p_rest:.1f} % of honest campaigns; "
                         f"no {' or '.join(names[i] for i in auto)} can bring the step to {100 * p:g} %",
                         hint="raise the fixed tolerance or make it auto too")
    if not est.sigma > 0:
        raise InputError(f"{', '.join(names[i] for i in auto)}: auto: this statistic does not vary for an honest "
                         f"campaign here (no redundancy), so no limit has a {100 * p:g} % risk",
                         hint="give a number in mm")
    bracket = getattr(est, "bracket", None)

    def factor(scale, given, start):
        """lam with P(the step fails) = p, limit i being lam * scale[i] where scale[i] > 0, else
        given[i]; bracketed from the events' exact probabilities where the estimator has them."""
        limits = lambda lam: [lam * c if c > 0 else g for c, g in zip(scale, given)]  # noqa: E731
        br = bracket(scale, [g if c == 0 else 0.0 for c, g in zip(scale, given)], p) if bracket else None
        return ex.solve(lambda lam: est.p(limits(lam))[0], p, start, bracket=br)

    base = [1.0 if f is None else 0.0 for f in fixed]
    start = 3.0 * est.sigma
    if len(auto) > 1:
        for i in auto:  # each auto statistic's own (1 - p) quantile
            base[i] = factor([1.0 if j == i else 0.0 for j in range(len(fixed))], [inf] * len(fixed), start)
        start = 1.0
    lam = factor(base, rest, start)
    return [lam * base[i] if f is None else f for i, f in enumerate(fixed)]


def statement(p: float) -> str:
    """The risk in words, with the warning over WARN_RISK."""
    s = f"an honest campaign fails it with probability {100 * p:.1f} % (instrument model)"
    if p > WARN_RISK:
        s += f" - WARNING: over {100 * WARN_RISK:g} %"
    return s


def campaign_risk(ps) -> float:
    """1 - prod(1 - p): the chance that an honest campaign fails at least one tolerance."""
    out = 1.0
    for p in ps:
        out *= 1.0 - p
    return 1.0 - out


# --------------------------------------------------------------------------- per step kind

def decide(ctx, step, keys, errors, estimator, check_number, share: int = 1) -> tuple[list[float], dict]:
    """The limits (mm) of a step's tolerances ``keys`` (numbers or auto) and their risk.

    ``share``: the number of auto decisions the step makes (the consistency check: each method's
    means and its inside fit); each then solves for 1 - (1 - p)^(1/share) (Sidak), so that the
    step as a whole fails an honest campaign with at most the stated p.

    errors()        -> the Linear zero-mean errors the statistics read, or their covariance (may
                       raise NotPropagated)
    estimator(cov)  -> an estimator with ``p(limits) -> (probability, standard error)``
    """
    values = [step[k] for k in keys]
    autos = [is_auto(v) for v in values]
    auto_keys = [k for k, a in zip(keys, autos) if a]
    try:
        q = errors()
    except uq.NotPropagated as exc:
        if auto_keys:
            raise InputError(f"{', '.join(auto_keys)}: auto needs the instrument's uncertainty model: {exc}",
                             hint=exc.hint or "give a shipped model or the sigma_* keys under instrument: in "
                                              "campaign.yaml, or a number in mm") from None
        return [check_number(v) for v in values], {"stated": False, "note": str(exc)}
    targets = sorted({auto_false_fail(v) for v, a in zip(values, autos) if a})
    if len(targets) > 1:
        raise InputError(f"{', '.join(auto_keys)}: the auto limits of one step state one false-fail probability "
                         f"for the step, got {', '.join(f'{100 * t:g} %' for t in targets)}")
    fixed = [None if a else check_number(v) for v, a in zip(values, autos)]
    est = estimator(q if isinstance(q, np.ndarray) else q.cov())
    step_target = targets[0] if targets else None
    share = max(int(share), 1)
    target = None if step_target is None else (
        step_target if share == 1 else float(-np.expm1(np.log1p(-step_target) / share)))
    limits = limits_for(est, fixed, target, list(keys)) if target is not None else fixed
    p, se = _sig(*est.p(limits))
    if target is not None:
        p = target  # the limits solve P = target (to a relative 1e-4 of the limit)
    info = {"stated": True, "tolerance": ", ".join(keys), "auto": bool(auto_keys), "target": target,
            **({"step_target": step_target, "shared_by": share} if target is not None and share > 1 else {}),
            "false_fail": p, "false_fail_se": se, "method": METHOD[est.kind], "statement": statement(p)}
    if len(keys) == 1:
        info["limit_mm"] = limits[0]
    else:
        info["limits_mm"] = dict(zip(keys, limits))
        inf = float("inf")
        info["false_fail_each"] = {k: _sig(est.p([lim if j == i else inf for j, lim in enumerate(limits)])[0])[0]
                                   for i, k in enumerate(keys)}
        if auto_keys:
            info["auto_keys"] = auto_keys
    if auto_keys:  # what the recipe's own numbers would risk here
        own = [_recipe_default(ctx, step, k) if a else f for k, a, f in zip(keys, autos, fixed)]
        if all(x is not None for x in own):
            d = {"false_fail": _sig(est.p(own)[0])[0]}
            d.update({"limit_mm": own[0]} if len(keys) == 1 else
                     {"limits_mm": {k: x for k, x, a in zip(keys, own, autos) if a}})
            info["recipe_default"] = d
    return limits, info


def _sig(*x) -> tuple[float, ...]:
    """Probabilities to 6 significant digits: their sampling error is far larger, and a short
    decimal reads back the same from JSON, the store and the workbook."""
    return tuple(float(f"{v:.6g}") for v in x)


GUARDED_NOT_HERE = ("decision rule guarded applies to measured values (the consistency means); "
                    "this statistic of zero-mean errors is judged against its limit as is, its risk stated")


def _rule(ctx, info: dict) -> dict:
    """The rule in force beside a repeatability or fit statistic's result (docs/uncertainty.md):
    under ``decision_rule: guarded`` it says that the guard band is not applied here, and why."""
    manifest = getattr(getattr(ctx, "campaign", None), "manifest", None)
    if getattr(manifest, "decision_rule", "simple") == "guarded":
        info["rule"] = GUARDED_NOT_HERE
    return info


def round_tolerance(ctx, step, key: str, names, frame: bool, check_number) -> tuple[float, dict]:
    """(limit mm, risk statement) of a round-repeatability tolerance (numeric or auto): the
    largest |deviation of a round from the mean of rounds| over points and axes."""

    limits, info = decide(ctx, step, [key], lambda: uq.round_errors(ctx, step, names, frame), _max_abs, check_number)
    return limits[0], _rule(ctx, info)


def residual_tolerance(ctx, step, key: str, cov, check_number) -> tuple[float, dict]:
    """(limit mm, risk) of a tolerance on the largest |residual| of an adjustment whose honest
    residuals have covariance ``cov`` (mm^2; a self-calibration's distance residuals)."""

    cov = np.asarray(cov, dtype=float)
    if cov.size and np.abs(np.diag(cov)).max() <= 1e-12 * np.abs(cov).max(initial=0.0) + 1e-300:
        cov = np.zeros_like(cov)
    limits, info = decide(ctx, step, [key], lambda: cov, _max_abs, check_number)
    return limits[0], _rule(ctx, info)


def fit_tolerance(ctx, step, errors, names, excl, check_number, share: int = 1) -> tuple[float, float, dict]:
    """(rms limit, max limit, risk) of a best fit's ``rms_tol`` and ``max_tol`` over all its rounds:
    the largest RMS of a round and the largest residual norm. ``errors()``: the residuals, stacked
    rounds x points x 3 (fieldcal.procedure.uncertainty.fit_errors)."""

    used = np.array([n not in set(excl) for n in names])
    (rms, mx), info = decide(ctx, step, ["rms_tol", "max_tol"], errors,
                             lambda cov: _fit(cov, len(cov) // (3 * len(names)), used), check_number, share)
    return rms, mx, _rule(ctx, info)


def locate_errors(ctx, step, names, free, excl):
    return lambda: uq.locate_errors(ctx, step, names, free, excl)


def transfer_errors(ctx, step, names, free, excl):
    return lambda: uq.transfer_errors(ctx, step, names, free, excl)


def inside_fit_errors(ctx, step, method: str, names, free, excl):
    """The residuals of the consistency check's inside station fitted on a method's field."""

    def errors():
        nominal = uq.field_linear(ctx, "inner/" + method)
        return uq.fit_errors(ctx, uq.Chain(ctx).rounds(step["inside"]), lambda k: nominal, names, free, excl)

    return errors


def consistency_en(ctx, step, method: str, ref, checks, free, excl) -> dict:
    """Per check point of one method: sigma outside and inside (k = 1), En per axis and its
    outcome, and the sigma of the difference with the correlations kept (the shared field);
    with ``errors``, what the tolerances read (for :func:`consistency_tolerance`; not stored)."""
    try:
        chain = uq.Chain(ctx)
        outside = chain.step(step["outside"])
        out_pts, out_rounds = outside["points"], outside["per_round"]
        nominal = uq.field_linear(ctx, "inner/" + method)
        in_rounds = []
        for r in chain.rounds(step["inside"]):
            pts_k, _ = ch.fitted_points([r[n] for n in ref], [nominal[n] for n in ref], [r[n] for n in checks], ref,
                                        free=free, exclude=excl)
            in_rounds.append(dict(zip(checks, pts_k)))
        in_pts = dict(zip(checks, ch.mean_of_rounds([[rd[n] for n in checks] for rd in in_rounds])))
    except uq.NotPropagated as exc:
        return {"stated": False, "note": str(exc)}
    pts = {}
    diffs = [ch.difference(in_pts[n], out_pts[n]) for n in checks]
    # the per-point covariances of both sides and of their difference (correlations kept), all
    # points at once (linear in the points, fieldcal.core.chains.covariances)
    k = len(checks)
    covs = [*ch.covariances([in_pts[n] for n in checks]), *ch.covariances([out_pts[n] for n in checks]),
            *ch.covariances(diffs)]
    for j, n in enumerate(checks):
        o, i = out_pts[n], in_pts[n]
        u_in, u_out = (np.sqrt(np.clip(np.diag(covs[j + s]), 0, None)) for s in (0, k))
        e = uq.en(i.value - o.value, u_in, u_out)
        pts[n] = {"u_out": u_out.tolist(), "u_in": u_in.tolist(), "En": e,
                  "outcome_en_axes": ["pass" if x <= uq.EN_LIMIT else "fail" for x in e],
                  "u_diff_correlated": np.sqrt(np.clip(np.diag(covs[j + 2 * k]), 0, None)).tolist()}
    # the mean differences and all 2N individual values per point, which both tolerances read
    # (their joint form: dense, so only up to uq.MAX_JOINT_POINTS check points)
    values = [rd[n] for rd in (*out_rounds, *in_rounds) for n in checks]
    try:
        uq.joint_size(checks, "the risk of the consistency tolerances")
        errors = {"linear": ch.stack([*diffs, *values])}
    except uq.NotPropagated as exc:
        errors = {"not_stated": exc}
    return {"stated": True, "points": pts, "errors": {**errors, "checks": len(checks),
                                                       "values": len(out_rounds) + len(in_rounds)}}


def consistency_tolerance(ctx, step, method: str, en: dict, check_number,
                          share: int = 1) -> tuple[float, float, dict]:
    """(mean_tol, all_tol, risk) of one method of the consistency check: the largest |mean inside
    - mean outside| and the largest difference among all 2N values, per check point and axis,
    sampled together. ``en``: :func:`consistency_en` of the method."""

    def errors():
        if not en.get("stated"):
            raise uq.NotPropagated(en.get("note"))
        if "not_stated" in en["errors"]:
            raise en["errors"]["not_stated"]
        return en["errors"]["linear"]

    n_checks, n_values = (en["errors"]["checks"], en["errors"]["values"]) if en.get("stated") else (0, 0)
    (mean_tol, all_tol), info = decide(ctx, step, ["mean_tol", "all_tol"], errors,
                                       lambda cov: _consistency(cov, n_checks, n_values), check_number, share)
    if info.get("stated"):
        info["false_fail_mean_tol"] = info["false_fail_each"]["mean_tol"]
        info["false_fail_all_tol"] = info["false_fail_each"]["all_tol"]
    return mean_tol, all_tol, info


def _recipe_default(ctx, step, key: str) -> float | None:
    """The recipe's default for the parameter a step's tolerance names (``$name``), if numeric."""
    raw = next((s for s in ctx.recipe.recipe.steps if s.id == step["id"]), None)
    ref = getattr(raw, key, None) if raw is not None else None
    if not (isinstance(ref, str) and ref.startswith("$")):
        return None
    spec = ctx.recipe.recipe.parameters.get(ref[1:])
    d = getattr(spec, "default", None)
    return float(d) if isinstance(d, (int, float)) and not isinstance(d, bool) else None


def _at(info: dict) -> str:
    """The false-fail probability an auto limit was solved for, and the step's when shared."""
    if info.get("shared_by", 1) > 1:
        return (f"{100 * info['target']:.3g} % ({100 * info['step_target']:g} % for the step over its "
                f"{info['shared_by']} auto decisions)")
    return f"{100 * info['target']:g} %"


def words(info: dict) -> str:
    s = _words(info)
    return f"{s}; {info['rule']}" if info.get("rule") else s


def _words(info: dict) -> str:
    if not info.get("stated"):
        return f"risk not stated: {info.get('note')}"
    if info.get("auto"):
        if "limit_mm" in info:
            s = (f"limit auto = {info['limit_mm']:.4f} mm at {_at(info)} false-fail "
                 f"(instrument model, this geometry)")
        else:
            lims = ", ".join(f"{k} = {info['limits_mm'][k]:.4f} mm" for k in info["auto_keys"])
            s = (f"limit{'s' if len(info['auto_keys']) > 1 else ''} auto {lims} at {_at(info)} "
                 f"false-fail for the step (instrument model, this geometry)")
        d = info.get("recipe_default")
        if d:
            own = d["limit_mm"] if "limit_mm" in d else " / ".join(f"{v:g}" for v in d["limits_mm"].values())
            s += (f"; the recipe's {own:g} mm" if isinstance(own, float) else f"; the recipe's {own} mm") + \
                (f" would fail {100 * d['false_fail']:.1f} % of honest campaigns")
        return s
    return info["statement"]
