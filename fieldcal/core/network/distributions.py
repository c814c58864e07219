"""Quantiles of the normal, chi-square and Student t distributions with the standard library only.

scipy.special would cost a CLI start a fifth of a second; these few quantiles are all the
statistics need (docs/network.md). The incomplete gamma and beta functions follow the series
and continued fractions of Numerical Recipes (Press et al., 2007, sec. 6.2 and 6.4); the
quantiles are found by bisection to full double precision.
"""

from __future__ import annotations

import math
from statistics import NormalDist

_N = NormalDist()
_EPS = 1e-16
_TINY = 1e-300


def norm_ppf(p: float) -> float:
    return _N.inv_cdf(p)


def norm_isf(p: float) -> float:
    return -_N.inv_cdf(p)


def _gamma_q(a: float, x: float) -> float:
    """Regularised upper incomplete gamma Q(a, x)."""
    if x <= 0:
        return 1.0
    if x < a + 1:
        return max(0.0, 1.0 - _gamma_p_series(a, x))
    return _gamma_q_cf(a, x)


def _gamma_p(a: float, x: float) -> float:
    """Regularised lower incomplete gamma P(a, x)."""
    if x <= 0:
        return 0.0
    if x < a + 1:
        return _gamma_p_series(a, x)
    return max(0.0, 1.0 - _gamma_q_cf(a, x))


def _gamma_p_series(a: float, x: float) -> float:
    lg = a * math.log(x) - x - math.lgamma(a)
    term = s = 1.0 / a
    ap = a
    for _ in range(100000):
        ap += 1
        term *= x / ap
        s += term
        if abs(term) < abs(s) * _EPS:
            break
    return s * math.exp(lg)


def _gamma_q_cf(a: float, x: float) -> float:
    lg = a * math.log(x) - x - math.lgamma(a)
    b = x + 1 - a
    c = 1 / _TINY
    d = 1 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2
        d = an * d + b
        d = _TINY if abs(d) < _TINY else d
        c = b + an / c
        c = _TINY if abs(c) < _TINY else c
        d = 1 / d
        delta = d * c
        h *= delta
        if abs(delta - 1) < _EPS:
            break
    return math.exp(lg) * h


def _betacf(a: float, b: float, x: float) -> float:
    qab, qap, qam = a + b, a + 1, a - 1
    c, d = 1.0, 1 - qab * x / qap
    d = 1 / (_TINY if abs(d) < _TINY else d)
    h = d
    for m in range(1, 10000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1 + aa * d
        d = 1 / (_TINY if abs(d) < _TINY else d)
        c = 1 + aa / c
        c = _TINY if abs(c) < _TINY else c
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1 + aa * d
        d = 1 / (_TINY if abs(d) < _TINY else d)
        c = 1 + aa / c
        c = _TINY if abs(c) < _TINY else c
        delta = d * c
        h *= delta
        if abs(delta - 1) < _EPS:
            break
    return h


def _beta_i(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta I_x(a, b)."""
    if x <= 0:
        return 0.0
    if x >= 1:
        return 1.0
    lbt = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x < (a + 1) / (a + b + 2):
        return math.exp(lbt) * _betacf(a, b, x) / a
    return 1 - math.exp(lbt) * _betacf(b, a, 1 - x) / b


def _bisect(f, lo: float, hi: float) -> float:
    """The root of a decreasing f on [lo, hi] (f(lo) > 0 > f(hi))."""
    for _ in range(400):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if f(mid) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def chi2_isf(q: float, dof: float) -> float:
    """x with P(chi2_dof > x) = q."""
    a = dof / 2
    hi = max(1.0, dof)
    while _gamma_q(a, hi / 2) > q:
        hi *= 2
    return _bisect(lambda x: _gamma_q(a, x / 2) - q, 0.0, hi)


def chi2_ppf(p: float, dof: float) -> float:
    """x with P(chi2_dof <= x) = p (the upper half through Q = 1 - p, which keeps its digits)."""
    if p > 0.5:
        return chi2_isf(1.0 - p, dof)
    a = dof / 2
    hi = max(1.0, dof)
    while _gamma_p(a, hi / 2) < p:
        hi *= 2
    return _bisect(lambda x: p - _gamma_p(a, x / 2), 0.0, hi)


def t_isf(q: float, dof: float) -> float:
    """t with P(T_dof > t) = q, for q < 0.5."""
    def upper(t):
        return 0.5 * _beta_i(dof / 2, 0.5, dof / (dof + t * t)) - q
    hi = 1.0
    while upper(hi) > 0:
        hi *= 2
    return _bisect(upper, 0.0, hi)
