"""Decisions that state their risk (docs/uncertainty.md).

For a tolerance on a statistic of zero-mean errors (the deviations of rounds from their mean,
the residuals of a best fit, the difference inside minus outside), the instrument model gives
the statistic's distribution for an honest campaign of this geometry: the errors are Gaussian
to first order with the covariance of the chain (fieldcal.core.chains); the statistic (a
maximum, an RMS) is not linear, so its distribution is sampled from that Gaussian (Monte Carlo
of the first-order model, JCGM 101), seeded from the step so that a rerun says the same.

- the false-fail probability of a numeric tolerance: P(statistic > limit);
- ``auto``: the limit is the (1 - p) quantile of the statistic, p the stated false-fail
  probability of the step (default 1 %);
- the campaign's overall false-fail risk: 1 - prod(1 - p_i) over its tolerances (the steps
  treated as independent, which they nearly are: each has its own shots).
"""

from __future__ import annotations

import hashlib
import math
import re

import numpy as np

from fieldcal.core import chains as ch
from fieldcal.errors import InputError
from fieldcal.procedure import uncertainty as uq

DEFAULT_FALSE_FAIL = 0.01
WARN_RISK = 0.05
N_SAMPLES = 20000
_AUTO = re.compile(r"^\s*auto\s*(?:\(?\s*([0-9]*\.?[0-9]+)\s*%\s*\)?)?\s*$", re.IGNORECASE)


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


def _rng(*key) -> np.random.Generator:
    h = hashlib.sha256("\0".join(map(str, key)).encode()).digest()
    return np.random.default_rng(int.from_bytes(h[:8], "little"))


def samples(q: ch.Linear, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, k) draws of the zero-mean errors of ``q`` (its covariance, first order)."""
    mats = [m for m in q.sens.values() if m.size]
    if not mats:
        return np.zeros((n, len(q.value)))
    S = np.hstack(mats)
    return rng.standard_normal((n, S.shape[1])) @ S.T


def max_abs(y: np.ndarray) -> np.ndarray:
    return np.abs(y).max(axis=1)


def fit_stats(y: np.ndarray, rounds: int, used: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest RMS and largest |residual| over the rounds, per draw; y (n, rounds * npts * 3)."""
    e = y.reshape(len(y), rounds, -1, 3)[:, :, used, :]
    norms = np.linalg.norm(e, axis=3)
    return np.sqrt((norms ** 2).mean(axis=2)).max(axis=1), norms.max(axis=(1, 2))


class Risk:
    """The sampled distribution of one step's statistic(s) for an honest campaign."""

    def __init__(self, key, q: ch.Linear, n: int = N_SAMPLES):
        self.q = q
        self.y = samples(q, n, _rng(*key))

    def p_fail(self, stat: np.ndarray, limit: float) -> float:
        return float(np.mean(stat > limit))

    @staticmethod
    def quantile(stat: np.ndarray, p: float) -> float:
        """The (1 - p) quantile of the statistic: ``np.quantile(stat, 1 - p)`` (linear), computed
        by numpy's own steps (virtual index (n - 1) q, the two order statistics around it, and
        numpy's two-sided lerp), so the same bits, without calling it: np.quantile imports
        numpy.ma, about a tenth of a fresh run's CPU (docs/performance.md)."""
        x = np.sort(np.asarray(stat, dtype=float).ravel())
        n = len(x)
        if math.isnan(x[-1]):  # NaNs sort last
            return float("nan")
        vi = (n - 1) * (1.0 - p)
        if vi >= n - 1:
            return float(x[-1])
        if vi < 0:
            return float(x[0])
        lo = math.floor(vi)
        g = vi - lo
        a, b = float(x[lo]), float(x[lo + 1])
        d = b - a
        return b - d * (1 - g) if g >= 0.5 else a + d * g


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

def round_tolerance(ctx, step, key: str, names, frame: bool, check_number) -> tuple[float, dict]:
    """(limit mm, risk statement) of a round-repeatability tolerance (numeric or auto)."""

    value = step[key]
    auto = is_auto(value)
    try:
        q = uq.round_errors(ctx, step, names, frame)
    except uq.NotPropagated as exc:
        if auto:
            raise InputError(f"{key}: auto needs the instrument's uncertainty model: {exc}") from None
        return check_number(value), {"stated": False, "note": str(exc)}
    stat = max_abs(Risk((ctx.procedure, step["id"], key), q).y)
    target = auto_false_fail(value) if auto else None
    limit = Risk.quantile(stat, target) if auto else check_number(value)
    p = float(np.mean(stat > limit))
    info = {"stated": True, "tolerance": key, "auto": auto, "target": target, "false_fail": p,
            "limit_mm": limit, "statement": statement(p)}
    fixed = _recipe_default(ctx, step, key) if auto else None
    if fixed is not None:  # what the recipe's own number would risk here
        info["recipe_default"] = {"limit_mm": fixed, "false_fail": float(np.mean(stat > fixed))}
    return limit, info


def _recipe_default(ctx, step, key: str) -> float | None:
    """The recipe's default for the parameter a step's tolerance names (``$name``), if numeric."""
    raw = next((s for s in ctx.recipe.recipe.steps if s.id == step["id"]), None)
    ref = getattr(raw, key, None) if raw is not None else None
    if not (isinstance(ref, str) and ref.startswith("$")):
        return None
    spec = ctx.recipe.recipe.parameters.get(ref[1:])
    d = getattr(spec, "default", None)
    return float(d) if isinstance(d, (int, float)) and not isinstance(d, bool) else None


def fit_tolerance(ctx, step, kind: str, names, free, excl, rms_tol: float, max_tol: float) -> dict:
    """The false-fail probability of a best fit's RMS and max tolerances over all its rounds."""

    try:
        q = uq.locate_errors(ctx, step, names, free, excl) if kind == "locate" else \
            uq.transfer_errors(ctx, step, names, free, excl)
    except uq.NotPropagated as exc:
        return {"stated": False, "note": str(exc)}
    n_rounds = len(q.value) // (3 * len(names))
    used = np.array([n not in set(excl) for n in names])
    rms, mx = fit_stats(Risk((ctx.procedure, step["id"], "fit"), q).y, n_rounds, used)
    p = float(np.mean((rms > rms_tol) | (mx > max_tol)))
    return {"stated": True, "tolerance": "rms_tol, max_tol", "auto": False, "false_fail": p,
            "statement": statement(p)}


def consistency_en(ctx, step, method: str, ref, checks, free, excl) -> dict:
    """Per check point of one method: sigma outside and inside (k = 1), En per axis and its
    outcome, and the sigma of the difference with the correlations kept (the shared field)."""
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
        in_pts = dict(zip(checks, ch.split(ch.mean([ch.stack([rd[n] for n in checks]) for rd in in_rounds]))))
    except uq.NotPropagated as exc:
        return {"stated": False, "note": str(exc)}
    pts = {}
    diffs = []
    for n in checks:
        o, i = out_pts[n], in_pts[n]
        diffs.append(ch.difference(i, o))
        diff = i.value - o.value
        e = uq.en(diff, i.sigma(), o.sigma())
        d_cov = i.cov() + o.cov() - ch.cross_cov(i, o) - ch.cross_cov(o, i)
        pts[n] = {"u_out": o.sigma().tolist(), "u_in": i.sigma().tolist(), "En": e,
                  "outcome_en_axes": ["pass" if x <= uq.EN_LIMIT else "fail" for x in e],
                  "u_diff_correlated": np.sqrt(np.clip(np.diag(d_cov), 0, None)).tolist()}

    # both tolerances from one sample: the mean differences and all 2N individual values per point
    values = [rd[n] for rd in (*out_rounds, *in_rounds) for n in checks]
    y = Risk((ctx.procedure, step["id"], method, "mean_tol, all_tol"), ch.stack([*diffs, *values])).y
    k = 3 * len(checks)
    mean_stat = max_abs(y[:, :k])
    v = y[:, k:].reshape(len(y), len(out_rounds) + len(in_rounds), len(checks), 3)
    all_stat = (v.max(axis=1) - v.min(axis=1)).reshape(len(y), -1).max(axis=1)
    fails_mean, fails_all = mean_stat > float(step["mean_tol"]), all_stat > float(step["all_tol"])
    p = float(np.mean(fails_mean | fails_all))
    return {"stated": True, "points": pts, "risk": {
        "stated": True, "tolerance": "mean_tol, all_tol", "auto": False, "false_fail": p,
        "false_fail_mean_tol": float(np.mean(fails_mean)), "false_fail_all_tol": float(np.mean(fails_all)),
        "statement": statement(p)}}


def words(info: dict) -> str:
    if not info.get("stated"):
        return f"risk not stated: {info.get('note')}"
    if info.get("auto"):
        s = (f"limit auto = {info['limit_mm']:.4f} mm at {100 * info['target']:g} % false-fail "
             f"(instrument model, this geometry)")
        d = info.get("recipe_default")
        if d:
            s += (f"; the recipe's {d['limit_mm']:g} mm would fail {100 * d['false_fail']:.1f} % of honest "
                  f"campaigns")
        return s
    return info["statement"]

