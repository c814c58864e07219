"""The exceedance estimators of fieldcal.core.exceedance against a large plain Monte Carlo of
the same Gaussian (docs/uncertainty.md §4): the probabilities within their sampling errors,
the solved limits at their stated probability, and the same answer for the same covariance."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.core import exceedance as ex
from fieldcal.procedure import risk

N_BIG = 200_000


def big_sample(cov, seed=0):
    L = ex.factor(cov)
    return np.random.default_rng(seed).standard_normal((N_BIG, L.shape[1])) @ L.T


def agree(p_new, se_new, p_big, extra=0.0):
    se_big = np.sqrt(max(p_big * (1 - p_big), 1e-12) / N_BIG)
    return abs(p_new - p_big) <= 4.5 * np.hypot(se_new, se_big) + extra


@st.composite
def covariances(draw, kmax=9):
    k = draw(st.integers(2, kmax))
    r = draw(st.integers(1, k))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    S = rng.standard_normal((k, r)) * rng.uniform(0.2, 2.0, size=(k, 1))
    return S @ S.T


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(covariances(), st.floats(0.002, 0.2))
def test_union_max_abs_matches_plain_monte_carlo(cov, q):
    y = big_sample(cov)
    stat = np.abs(y).max(axis=1)
    t = float(np.quantile(stat, 1 - q))
    est = risk._Linear(cov, np.eye(len(cov)), np.zeros(len(cov), dtype=int))
    p, se = est.p([t])
    assert agree(p, se, float(np.mean(stat > t))), (p, se, np.mean(stat > t))
    # auto: the solved limit is exceeded with the stated probability in the plain sample
    lim = risk.limits_for(est, [None], 0.01, ["tol"])[0]
    assert agree(float(np.mean(stat > lim)), 0.0, 0.01, extra=4.5 * se)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(2, 3), st.integers(3, 5))
def test_radial_fit_statistics_match_plain_monte_carlo(seed, rounds, npts):
    rng = np.random.default_rng(seed)
    k = rounds * npts * 3
    S = rng.standard_normal((k, k - 2)) * 0.01
    cov = S @ S.T
    used = np.ones(npts, dtype=bool)
    used[0] = rng.random() < 0.5
    y = big_sample(cov).reshape(N_BIG, rounds, npts, 3)[:, :, used, :]
    norms = np.linalg.norm(y, axis=3)
    rms, mx = np.sqrt((norms ** 2).mean(axis=2)).max(axis=1), norms.max(axis=(1, 2))
    est = risk._Fit(cov, rounds, used)
    for q in (0.05, 0.01):
        t_rms, t_max = float(np.quantile(rms, 1 - q)), float(np.quantile(mx, 1 - q))
        p, se = est.p([t_rms, t_max])
        assert agree(p, se, float(np.mean((rms > t_rms) | (mx > t_max)))), (p, se)
    # both auto: the step as a whole fails with 1 %, each limit scaled from its own quantile
    lr, lm = risk.limits_for(est, [None, None], 0.01, ["rms_tol", "max_tol"])
    assert agree(float(np.mean((rms > lr) | (mx > lm))), 0.0, 0.01, extra=4.5 * 0.15 * 0.01)
    # one auto: with the other limit as given
    lr2 = risk.limits_for(est, [None, 2 * lm], 0.01, ["rms_tol", "max_tol"])[0]
    assert agree(float(np.mean((rms > lr2) | (mx > 2 * lm))), 0.0, 0.01, extra=4.5 * 0.15 * 0.01)


def test_consistency_events_match_plain_monte_carlo():
    rng = np.random.default_rng(3)
    checks, values = 2, 6
    k = 3 * checks
    n = k + values * k
    S = rng.standard_normal((n, n - 3)) * 0.01
    cov = S @ S.T
    y = big_sample(cov, 1)
    mean_stat = np.abs(y[:, :k]).max(axis=1)
    v = y[:, k:].reshape(N_BIG, values, k)
    all_stat = (v.max(axis=1) - v.min(axis=1)).max(axis=1)
    t1, t2 = float(np.quantile(mean_stat, 0.98)), float(np.quantile(all_stat, 0.97))
    est = risk._consistency(cov, checks, values)
    p, se = est.p([t1, t2])
    assert agree(p, se, float(np.mean((mean_stat > t1) | (all_stat > t2))))
    p_all, se_all = est.p([np.inf, t2])
    assert agree(p_all, se_all, float(np.mean(all_stat > t2)))


def test_same_covariance_same_answer_and_the_cache():
    rng = np.random.default_rng(9)
    S = rng.standard_normal((12, 8))
    cov = S @ S.T
    a = risk._max_abs(cov)
    assert risk._max_abs(cov.copy()) is a  # cached by the covariance's digest
    fresh = risk._Linear(cov, np.eye(12), np.zeros(12, dtype=int))
    assert fresh.p([3.0]) == a.p([3.0])  # the same draws: the same bits
    assert ex.digest_of(cov) == ex.digest_of(cov * (1 + 1e-15)) != ex.digest_of(cov * 1.001)
    assert risk._max_abs(cov * 1.001) is not a


def test_a_stated_risk_moves_smoothly_with_the_covariance():
    """Common random numbers: a covariance changed in its 8th digit (another BLAS, another
    order of a sum) changes the stated risk by about as much, not by its sampling error."""
    rng = np.random.default_rng(10)
    S = rng.standard_normal((12, 8))
    cov = S @ S.T
    limit = [2.5 * float(np.sqrt(np.diag(cov).max()))]
    p0, se0 = risk._Linear(cov, np.eye(12), np.zeros(12, dtype=int)).p(limit)
    p1, _ = risk._Linear(cov * (1 + 1e-8), np.eye(12), np.zeros(12, dtype=int)).p(limit)
    assert se0 > 0 and p0 > 0
    assert abs(p1 - p0) < 1e-5 * p0 + 1e-12, (p0, p1, se0)
    assert ex.seed_of(cov) == ex.seed_of(cov * 1.001)  # shapes only


def test_zero_covariance_states_zero_and_refuses_auto():
    import pytest

    from fieldcal.errors import InputError

    est = risk._max_abs(np.zeros((4, 4)))
    assert est.p([0.01]) == (0.0, 0.0)
    with pytest.raises(InputError, match="does not vary"):
        risk.limits_for(est, [None], 0.01, ["residual_tol"])


def test_the_stdlib_distributions_are_scipys():
    from scipy.special import gammaincc, ndtr, ndtri

    x = np.r_[0.0, np.geomspace(1e-6, 40, 300), np.inf]
    ref = ndtr(-x)
    assert np.allclose(ex.norm_sf(x), ref, rtol=1e-12, atol=1e-290)  # both subnormal at x = 40
    q = np.geomspace(1e-300, 0.5, 500)
    assert np.allclose(ex.norm_isf(q), -ndtri(q), rtol=1e-13, atol=1e-15)
    for r in (1, 2, 3, 8, 21, 84, 301):
        ref = gammaincc(r / 2, x * x / 2)
        got = ex.chi_sf(r, x)
        live = ref > 1e-290
        assert np.allclose(got[live], ref[live], rtol=1e-11, atol=0), r
        assert got[0] == 1.0 and got[-1] == 0.0


def test_an_auto_limit_moves_smoothly_with_the_covariance():
    """The bracketed solve answers the root of the secant through its final bracket: where it
    stops (one evaluation more or less, which the last digits of a covariance may decide) moves
    a limit to second order only (docs/uncertainty.md §4, solving an auto limit)."""
    worst = 0.0
    for seed in range(16):
        rng = np.random.default_rng(200 + seed)
        S = rng.standard_normal((12, 8)) * rng.uniform(0.2, 2.0, size=(12, 1))
        cov = S @ S.T
        lims = []
        for k in range(4):
            E = rng.standard_normal(cov.shape) * 1e-8
            c = cov * (1 + (E + E.T) / 2) if k else cov
            est = risk._Linear(c, np.eye(12), np.zeros(12, dtype=int))
            calls = []
            p = est.p
            est.p = lambda lim, p=p, calls=calls: calls.append(lim) or p(lim)
            lims.append(risk.limits_for(est, [None], 0.01, ["tol"])[0])
            assert len(calls) <= 7, calls  # bracketed from the events' exact probabilities
        worst = max(worst, max(abs(x / lims[0] - 1) for x in lims))
    assert worst < 1e-7, worst  # stopping at the last point evaluated: up to 7e-7 here


def test_the_union_bracket_holds_the_root():
    rng = np.random.default_rng(4)
    S = rng.standard_normal((10, 6))
    cov = S @ S.T
    est = risk._Linear(cov, np.eye(10), np.zeros(10, dtype=int))
    lo, hi, slope = est.bracket([1.0], [0.0], 0.01)
    assert lo <= hi and slope < 0
    assert est.p([hi])[0] <= 0.01  # the estimate never exceeds the sum of the events' probabilities
    lim = risk.limits_for(est, [None], 0.01, ["tol"])[0]
    assert lo * 0.9 < lim <= hi
