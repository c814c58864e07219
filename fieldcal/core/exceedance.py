"""How often a statistic of zero-mean Gaussian errors exceeds a limit, and the limit it exceeds
with a given probability (docs/uncertainty.md §4).

The errors are ``y = L z`` with ``z ~ N(0, I_r)`` (``L`` a factor of their covariance). Every
statistic fieldcal limits is positively homogeneous in ``y`` (``stat(c y) = c stat(y)``, c > 0):
a largest |component|, a largest difference, an RMS, a largest norm. Two estimators use that,
each far more precise per draw than counting draws over the limit:

- :class:`Union`: the statistic is the largest of ``|a_j . z| / t_j`` over linear events j
  (a largest |deviation|, |mean difference| or difference between two values). The
  probability of the union of the events is estimated by the conditional (ALOE) estimator of
  Adler, Blanchet and Liu (Ann. Appl. Probab. 22, 2012; after Naiman and Priebe, JASA 96,
  2001): with P_j the exact probability of event j and S their sum, draw an event j with
  probability P_j / S (stratified), draw z conditionally on that event, count the events N
  that occur; ``S / N`` is unbiased for P(union) and lies between max P_j and S, so its
  relative error is small at any probability, also the rare ones.
- :class:`Radial`: any homogeneous statistic (a best fit's RMS and largest residual norm).
  ``z = rho u`` with u uniform on the sphere and rho ~ chi_r independent of it, so
  ``P(stat > t) = E_u[Q_r(t / stat(L u))]``, Q_r the chi_r survival function: directional
  simulation (Bjerager 1988, Ditlevsen et al. 1990), the radial part integrated exactly.

Both state their standard error; both are functions of the covariance and a seed only, so the
same geometry gives the same answer, and a rerun says the same. Pure numpy and the standard
library (a run imports no scipy, docs/performance.md).
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict

import numpy as np

N_UNION = 1000     # draws of the union estimator (relative error about 0.5 % at a 1 % risk)
N_RADIAL = 4000    # directions of the radial estimator (about 7 % at a 1 % risk)
_RANK_TOL = 1e-12  # eigenvalues below this fraction of the largest are zero (a rank-deficient set)


_SQRT2 = math.sqrt(2.0)


def _erfc(x) -> np.ndarray:
    """math.erfc over an array (double precision; numpy has none, and a run imports no scipy)."""
    x = np.asarray(x, dtype=float)
    return np.fromiter(map(math.erfc, x.ravel()), float, count=x.size).reshape(x.shape)


def norm_sf(x) -> np.ndarray:
    """P(N(0, 1) > x)."""
    return 0.5 * _erfc(np.asarray(x, dtype=float) / _SQRT2)


# Acklam's rational approximation of the normal quantile (relative error 1.15e-9), then one
# Halley step on math.erfc: to double precision
_A = (-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02, 1.383577518672690e+02,
      -3.066479806614716e+01, 2.506628277459239e+00)
_B = (-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02, 6.680131188771972e+01,
      -1.328068155288572e+01)
_C = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00, -2.549732539343734e+00,
      4.374664141464968e+00, 2.938163982698783e+00)
_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00)


def norm_isf(q) -> np.ndarray:
    """x with P(N(0, 1) > x) = q, for 0 < q <= 0.5 (x >= 0); inf at q = 0."""
    q = np.asarray(q, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        tail = q < 0.02425
        if tail.all():  # each value by its own branch: the other is not computed (the same bits)
            x = _isf_tail(q)
        elif not tail.any():
            x = _isf_mid(q)
        else:
            x = np.where(tail, _isf_tail(q), _isf_mid(q))
        e = norm_sf(x) - q  # Halley on P(N > x) = q
        w = e * np.sqrt(2.0 * np.pi) * np.exp(0.5 * x * x)
        x = np.where(np.isfinite(x) & (q > 0), x + w / (1.0 - 0.5 * x * w), np.inf)
    return x


def _isf_tail(q):
    t = np.sqrt(-2.0 * np.log(q))
    return -np.polyval(_C, t) / np.polyval(_D + (1.0,), t)


def _isf_mid(q):
    u = q - 0.5
    r = u * u
    return -np.polyval(_A, r) * u / np.polyval(_B + (1.0,), r)


_HORNER_MAX = 600.0  # h = x^2 / 2 up to which the series is summed by Horner (its sum < e^h)


def chi_sf(r: int, x) -> np.ndarray:
    """P(chi_r > x), x >= 0: the finite series of the regularised upper incomplete gamma
    Q(r/2, h), h = x^2/2, for an integer r (Abramowitz and Stegun 26.4.4, 26.4.5):
    ``e^-h sum_k h^k / Gamma(k + 1)`` over k = 0 .. r/2 - 1 (even r) or k = 1/2 .. r/2 - 1 plus
    erfc(sqrt h) (odd r). Summed by Horner's rule for h <= 600 (the partial sums stay below e^h,
    e^-h is a normal number), beyond that term by term in logs (where e^-h underflows)."""
    x = np.asarray(x, dtype=float)
    h = 0.5 * x * x
    finite = np.isfinite(h) & (h > 0)
    hs = np.where(finite, h, 1.0)
    if r % 2 == 0:
        k = np.arange(r // 2, dtype=float)
        first = np.zeros_like(hs)
    else:
        k = np.arange(1, (r + 1) // 2, dtype=float) - 0.5
        first = _erfc(np.sqrt(hs))
    out = first
    if len(k):
        near = hs <= _HORNER_MAX
        series = np.empty_like(hs)
        if near.any():
            hn = hs[near] if not near.all() else hs
            acc = np.ones_like(hn)  # 1 + h/k1 (1 + h/k2 (...)): term k+1 over term k is h/(k+1)
            for kk in k[:0:-1]:
                acc *= hn
                acc /= kk
                acc += 1.0
            lead = np.exp(-hn) if k[0] == 0 else np.exp(0.5 * np.log(hn) - hn - math.lgamma(k[0] + 1.0))
            series[near] = lead * acc
        if not near.all():
            hf = hs[~near]
            lg = np.array([math.lgamma(v + 1.0) for v in k])
            series[~near] = np.exp(np.log(hf)[:, None] * k[None, :] - hf[:, None] - lg[None, :]).sum(axis=1)
        out = first + series
    return np.where(finite, np.minimum(out, 1.0), np.where(h > 0, 0.0, 1.0))


def factor(cov) -> np.ndarray:
    """(k, k) with ``cov = L L^T``: the symmetric square root V sqrt(W) V^T (eigenvalues below
    the numerical rank taken as zero); an empty (k, 0) when the covariance is zero. Unlike the
    eigenvectors themselves (whose signs and, for repeated eigenvalues, directions are
    arbitrary), the symmetric root is unique and moves smoothly with the covariance, so with
    draws seeded from the shapes only (``seed_of``) a stated risk does too."""
    c = np.asarray(cov, dtype=float)
    c = 0.5 * (c + c.T)
    if not c.size or not np.any(c):
        return np.zeros((len(c), 0))
    w, v = np.linalg.eigh(c)
    keep = w > w.max() * _RANK_TOL
    vk = v[:, keep]
    return (vk * np.sqrt(w[keep])) @ vk.T


def digest_of(*parts) -> str:
    """A digest of arrays (rounded to about 12 significant digits of their largest entry, so
    that the last bits of a covariance do not change it) and strings: the key of a cached
    estimator (the same covariance, the same estimator)."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            a = np.asarray(p, dtype=float)
            scale = float(np.abs(a).max()) if a.size else 0.0
            h.update(f"{a.shape} {scale:.12g}".encode())
            if scale > 0:
                h.update(np.rint(a / scale * 1e12).astype(np.int64).tobytes())
        else:
            h.update(str(p).encode())
        h.update(b"\0")
    return h.hexdigest()


def seed_of(*parts) -> int:
    """The seed of an estimator's draws: from the shapes of the arrays and the strings only,
    never their values. Two covariances of one geometry then use the same standard normal draws
    (common random numbers), so a stated risk moves smoothly with the covariance: a change in
    its last digits (another BLAS, the order of a sum) changes the statement by as little, where
    a seed from the values would draw a new sample and move it by its sampling error."""
    h = hashlib.sha256()
    for p in parts:
        h.update((f"array{np.shape(p)}" if isinstance(p, np.ndarray) else str(p)).encode())
        h.update(b"\0")
    return int.from_bytes(h.digest()[:8], "little")


_DRAWS: OrderedDict = OrderedDict()  # (estimator, seed, n, r) -> its draws, read-only
_DRAWS_BYTES = 48 * 2**20            # kept while their sizes sum to at most this


def _draws(kind: str, seed: int, n: int, r: int) -> tuple[np.ndarray, ...]:
    """An estimator's random draws: a function of (kind, seed, n, r) only, so they are drawn once
    per process and shared (the seed comes from the shapes, ``seed_of``: every campaign of one
    geometry in a batch or ``simulate --runs`` draws the same numbers). Read-only arrays."""
    key = (kind, seed, n, r)
    hit = _DRAWS.get(key)
    if hit is not None:
        _DRAWS.move_to_end(key)
        return hit
    rng = np.random.default_rng(seed)
    if kind == "union":
        z0 = rng.standard_normal((n, r))
        u = rng.random(n)
        sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
        hit = (z0, u, sign, (np.arange(n) + rng.random()) / n)  # the last: a stratified event choice
    else:  # directions uniform on the sphere
        z = rng.standard_normal((n, max(r, 1)))[:, :r]
        norm = np.linalg.norm(z, axis=1)
        hit = (z / np.where(norm > 0, norm, 1.0)[:, None],)
    for a in hit:
        a.flags.writeable = False
    _DRAWS[key] = hit
    while sum(a.nbytes for d in _DRAWS.values() for a in d) > _DRAWS_BYTES and len(_DRAWS) > 1:
        _DRAWS.popitem(last=False)
    return hit


class Union:
    """P(max_j |a_j . z| / t_j > 1) for rows a_j of ``A`` (m, r) and thresholds t (m,)."""

    def __init__(self, A, seed: int, n: int = N_UNION):
        A = np.asarray(A, dtype=float)
        self.s = np.linalg.norm(A, axis=1)  # sigma of each event's linear form
        live = self.s > 0
        self.A = A[live]
        self.s = self.s[live]
        self.live = live
        self.n = n
        z0, self.u, self.sign, self.v = _draws("union", seed, n, A.shape[1])
        self.y0 = z0 @ self.A.T                      # (n, m) each event's form at z0
        unit = self.A / self.s[:, None]
        self.g = unit @ self.A.T                     # g[j, i] = a_i . a_j / |a_j|: row j moves along a_j
        self.rows = np.arange(n)

    def _events(self, t):
        """(thresholds, sigmas, forms at z0, moves) of the events that can occur (a finite
        threshold): an event with an infinite one has probability 0, is never drawn and never
        counted, so leaving it out changes no number; done when it saves work."""
        fin = t < np.inf
        if fin.all() or np.count_nonzero(fin) > 0.7 * len(t):
            return t, self.s, self.y0, self.g
        idx = np.flatnonzero(fin)
        return t[idx], self.s[idx], self.y0[:, idx], self.g[np.ix_(idx, idx)]

    def p(self, t) -> tuple[float, float]:
        """(probability, its standard error) that some |a_j . z| exceeds t_j."""
        t = np.broadcast_to(np.asarray(t, dtype=float), self.live.shape)[self.live]
        if not len(t):
            return 0.0, 0.0
        t, s, y0, g = self._events(t)
        if not len(t):
            return 0.0, 0.0
        c = t / s
        pj = 2.0 * norm_sf(c)
        S = float(pj.sum())
        if S == 0.0:
            return 0.0, 0.0
        cum = np.cumsum(pj) / S
        j = np.minimum(np.searchsorted(cum, self.v, side="right"), len(pj) - 1)
        # the event's standardised form, drawn from |N(0, 1)| > c_j with one uniform
        x = norm_isf(self.u * pj[j] / 2.0) * self.sign
        x = np.where(np.isfinite(x), x, c[j] * self.sign)
        shift = x - y0[self.rows, j] / s[j]  # move z0 along a_j / |a_j|
        y = g[j]
        y *= shift[:, None]
        y += y0
        np.abs(y, out=y)
        count = np.maximum(np.count_nonzero(y > t, axis=1), 1)  # the drawn event occurs by construction
        est = S / count
        return float(min(est.mean(), 1.0)), float(est.std() / np.sqrt(self.n))

    def bracket(self, scale, fixed, p: float) -> tuple[float, float, float | None] | None:
        """(lo, hi, slope) around the lam with P = p when event j's threshold is ``lam * scale_j``
        (scale_j > 0) or ``fixed_j``: from the exact event probabilities P_j, which bound the
        union, max P_j <= P <= sum P_j. At ``hi`` the sum is p, so the estimate (never above
        the sum: S / N with N >= 1) is at most p; at ``lo`` the largest P_j alone is p, so P is
        at least p (the estimate about as much, within its error). ``slope``: d log(sum) /
        d log(lam) at hi (None if unknown), which the union's is close to where the sum is close
        to it. None when there is no such bracket (no scaled event, or the fixed ones alone sum
        to p)."""
        scale = np.broadcast_to(np.asarray(scale, dtype=float), self.live.shape)[self.live]
        fixed = np.broadcast_to(np.asarray(fixed, dtype=float), self.live.shape)[self.live]
        on = scale > 0
        if not on.any():
            return None
        rest = float(2.0 * norm_sf(fixed[~on] / self.s[~on]).sum()) if (~on).any() else 0.0
        q = p - rest
        if not q > 0:
            return None
        k = scale[on] / self.s[on]  # event j's standardised threshold per unit lam
        kmin = float(k.min())
        lo = float(norm_isf(p / 2.0)) / kmin
        hi = float(norm_isf(q / (2.0 * len(k)))) / kmin  # Bonferroni: every P_j at most the largest
        # the sum's own root, by Newton on log sum against log lam from hi (a few steps; kept
        # only where the sum is at most p there), and the sum's slope in logs there
        ll, best = math.log(hi), (hi, None)
        for _ in range(8):
            xk = math.exp(ll) * k
            tot = float(2.0 * norm_sf(xk).sum())
            slope = float(-(xk * np.exp(-0.5 * xk * xk)).sum()) * math.sqrt(2.0 / math.pi) / tot if tot > 0 else 0.0
            if not (tot > 0 and slope < 0):
                break
            if tot <= q and (best[1] is None or math.exp(ll) <= best[0]):
                best = (math.exp(ll), slope)
            step = (math.log(tot) - math.log(q)) / slope
            if abs(step) < 1e-9:
                break
            ll -= step
        hi, slope = best
        return min(lo, hi), hi, slope


class Radial:
    """P(max_k stat_k(L z) / t_k > 1) for homogeneous statistics ``stats(y) -> (n,) arrays``."""

    def __init__(self, L, stats, seed: int, n: int = N_RADIAL):
        L = np.asarray(L, dtype=float)
        self.r = L.shape[1]
        (u,) = _draws("radial", seed, n, self.r)
        self.s = [np.asarray(x, dtype=float) for x in stats(u @ L.T)]  # each statistic at radius 1
        self.n = n

    def _q(self, x) -> np.ndarray:
        return chi_sf(self.r, x)

    def p(self, limits) -> tuple[float, float]:
        """(probability, its standard error) that some statistic k exceeds limits[k]."""
        if self.r == 0:
            return 0.0, 0.0
        h = np.max([s / t for s, t in zip(self.s, limits)], axis=0)
        with np.errstate(divide="ignore"):
            v = self._q(np.where(h > 0, 1.0 / h, np.inf))
        return float(v.mean()), float(v.std() / np.sqrt(self.n))


def solve(prob, p: float, start: float, rtol: float = 1e-4,
          bracket: tuple[float, float, float | None] | None = None) -> float:
    """lam > 0 with prob(lam) = p for a decreasing prob, to ``rtol`` in log lam: bracketed from
    ``start`` by factors of 2, then false position (Illinois) on log prob against log lam,
    nearly a straight line. With ``bracket`` (lo, hi, slope: prob is about p or more at lo, at
    most p at hi, and log prob falls with about this slope in log lam there), the search starts
    at hi and steps down by the slope (a quarter further than it says) until prob passes p,
    which brackets the root tightly in two or three evaluations; lo (and factors of 2 below it)
    only when that does not. It stops where the bracket is narrower than rtol or where the
    secant puts the root within rtol / 4 of the point just evaluated, and returns the root of
    the secant through the final bracket (so that stopping one evaluation earlier or later
    changes the answer to second order only: a covariance's last digits do not move it)."""
    f = lambda x: np.log(max(prob(float(np.exp(x))), 1e-300)) - np.log(p)  # noqa: E731
    a = b = None
    if bracket is not None:
        lo, hi, slope = bracket
        b = float(np.log(hi))
        fb = f(b)
        if fb <= 0 and slope is not None and slope < 0:
            for _ in range(3):
                x = b - 1.25 * fb / slope - rtol
                fx = f(x)
                if fx >= 0:
                    a, fa = x, fx
                    break
                b, fb = x, fx
        if a is None and fb <= 0:
            a = min(float(np.log(lo)), b)
            fa = f(a) if a < b else fb
    if a is None:
        a = b = float(np.log(start)) if bracket is None else b
        fa = fb = f(a) if bracket is None else fb
    step = np.log(2.0)
    for _ in range(2000):  # too likely: a larger limit
        if fb <= 0:
            break
        a, fa = b, fb
        b += step
        fb = f(b)
    for _ in range(2000):  # too rare: a smaller limit
        if fa >= 0:
            break
        b, fb = a, fa
        a -= step
        fa = f(a)
    if fb > 0 or fa < 0:
        raise ValueError(f"no limit with probability {p}: from {prob(float(np.exp(a)))} to {prob(float(np.exp(b)))}")
    side = 0
    wa, wb = fa, fb  # the values false position steers by (Illinois halves the stale one)
    for _ in range(60):
        if b - a < rtol or fa == fb:
            break
        x = b - wb * (b - a) / (wb - wa)
        fx = f(x)
        if fx == 0:
            return float(np.exp(x))
        near = abs(fx) * (b - a) < 0.25 * rtol * abs(fb - fa)  # the secant puts the root within rtol / 4 of x
        if fx > 0:
            a, fa, wa = x, fx, fx
            if side == 1:
                wb /= 2
            side = 1
        else:
            b, fb, wb = x, fx, fx
            if side == -1:
                wa /= 2
            side = -1
        if near:
            break
    # the root of the secant through the bracket's own values: where the search stops (one
    # evaluation more or less, as a covariance's last digits may decide) moves it to second order
    return float(np.exp(b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)))
