"""Error propagation: the paper's sequential eq. 5, the rigorous Jacobian, GUM-S1 Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest

from fieldcal.core import propagation as pr
from fieldcal.core import selfcal as sc

SD = 0.01  # mm, paper sec. 4
S3 = np.sqrt(3)
TETRA = (5000.0, 2500.0, 5000 * S3 / 2, 2500.0, 5000 * S3 / 6, 5000 * np.sqrt(2 / 3))
TRI = (5000.0, 0.0, 4330.127, 0.0, 0.0, 4082.483)
GENERAL = (5000.0, 2500.0, 3700.0, 3200.0, 5500.0, 3000.0)


def pair_d(u):
    x = sc.unknowns_to_coordinates(np.array(u))
    return np.array([np.linalg.norm(x[a] - x[b]) for a, b in sc.PAIRS_4])


def calib(u, sigma=SD):
    x = sc.unknowns_to_coordinates(np.array(u))
    rec = [(f"M{b + 1}", f"M{a + 1}", float(np.linalg.norm(x[a] - x[b])), sigma)
           for b in range(4) for a in range(b + 1, 4)]
    return sc.calibrate(sc.observations(rec))


def test_sequential_matches_paper_eq7_regular_tetrahedron():
    # Hu et al. 2014, eq. 7: sigma of x2, x3, y3, x4, y4, z4 over sigma_d
    expected = [1, 3 / 2, 5 * S3 / 6, 3 / 2, np.sqrt(619 / 108), np.sqrt(661 / 216)]
    seq = pr.sequential(pair_d(TETRA), SD)
    assert np.allclose(seq.sigma / SD, expected, rtol=1e-12)
    # paper sec. 4: "sigma_m = 16.375 sigma_d" (it is the variance sum over sigma_d^2)
    assert np.isclose(np.sum(seq.sigma**2) / SD**2, 16.375, rtol=1e-12)


def test_sequential_matches_paper_eq6_tri_rectangular():
    x2, y3, z4 = TRI[0], TRI[2], TRI[5]
    # Hu et al. 2014, eq. 6
    expected = [1, np.sqrt(2 * (1 + y3**2 / x2**2)), 1, np.sqrt(2 * (1 + z4**2 / x2**2)),
                np.sqrt(2 * (1 + z4**2 / y3**2)), 1]
    seq = pr.sequential(pair_d(TRI), SD)
    assert np.allclose(seq.sigma / SD, expected, rtol=1e-12)
    # paper sec. 4: "sigma_m ~ 13.611 sigma_d" for layout 1 (variance sum over sigma_d^2)
    assert np.isclose(np.sum(seq.sigma**2) / SD**2, 13.611, atol=5e-4)


@pytest.mark.parametrize("u", [TETRA, TRI, GENERAL])
def test_sequential_term_by_term_paper_eq5(u):
    """Every squared coefficient of eq. 5, typed as the paper prints it."""
    d21, d31, d32, d41, d42, d43 = pair_d(u)
    x2, x3, y3, x4, y4, z4 = u
    seq = pr.sequential(pair_d(u), SD)
    t = {k: {name: c * c for name, c, _ in v} for k, v in seq.terms.items()}
    assert t["x2"] == {"d21": 1.0}
    assert np.isclose(t["x3"]["d32"], d32**2 / x2**2)
    assert np.isclose(t["x3"]["d31"], d31**2 / x2**2)
    assert np.isclose(t["x3"]["x2"], 0.25 * ((d32**2 - d31**2) / x2**2 + 1) ** 2)
    assert np.isclose(t["y3"]["d31"], d31**2 / (d31**2 - x3**2))
    assert np.isclose(t["y3"]["x3"], x3**2 / (d31**2 - x3**2), atol=1e-15)
    assert np.isclose(t["x4"]["d42"], d42**2 / x2**2)
    assert np.isclose(t["x4"]["d41"], d41**2 / x2**2)
    assert np.isclose(t["x4"]["x2"], 0.25 * ((d42**2 - d41**2) / x2**2 + 1) ** 2)
    assert np.isclose(t["y4"]["d43"], d43**2 / y3**2)
    assert np.isclose(t["y4"]["d41"], d41**2 / y3**2)
    assert np.isclose(t["y4"]["d31"], d31**2 / y3**2)
    assert np.isclose(t["y4"]["x3"], x4**2 / y3**2, atol=1e-15)
    assert np.isclose(t["y4"]["x4"], x3**2 / y3**2, atol=1e-15)
    assert np.isclose(t["y4"]["y3"], 0.25 * ((d43**2 - d41**2 - d31**2 + 2 * x3 * x4) / y3**2) ** 2,
                      atol=1e-12)
    r = d41**2 - x4**2 - y4**2
    assert np.isclose(t["z4"]["d41"], d41**2 / r)
    assert np.isclose(t["z4"]["x4"], x4**2 / r, atol=1e-15)
    assert np.isclose(t["z4"]["y4"], y4**2 / r, atol=1e-15)
    # the input sigmas of the intermediate terms are the earlier results (eq. 5)
    assert dict((n, s) for n, _, s in seq.terms["y4"])["y3"] == pytest.approx(seq.sigma[2])


def test_sequential_equals_rigorous_for_tri_rectangular():
    # x3 = x4 = y4 = 0 removes every correlated term (paper discussion of eq. 6)
    d = pair_d(TRI)
    rig = np.sqrt(np.diag(pr.rigorous_closed_form(d, SD)))
    assert np.allclose(pr.sequential(d, SD).sigma, rig, rtol=1e-9)


def test_rigorous_regular_tetrahedron():
    # derived here from J Sigma J^T (not in the paper): variance sum 28/3 sigma_d^2
    cov = pr.rigorous_closed_form(pair_d(TETRA), SD)
    s = np.sqrt(np.diag(cov)) / SD
    assert np.allclose(s[[0, 1, 2, 3]], [1, 1.5, S3 / 2, 1.5], rtol=1e-9)
    assert np.isclose(np.trace(cov) / SD**2, 28 / 3, rtol=1e-9)


def _chi2_check(mc, cov_ref, mean_ref, n):
    """Chi-square-style bounds: each variance ratio and the mean (Hotelling-like) statistic."""
    var_ratio = np.diag(mc.cov) / np.diag(cov_ref)
    z = (var_ratio - 1) / np.sqrt(2 / (n - 1))
    assert np.all(np.abs(z) < 5), z
    diff = mc.mean - mean_ref
    t2 = n * diff @ np.linalg.solve(cov_ref, diff)
    assert t2 < 33.0, t2            # chi2(6) 99.999 % quantile is 33.1


@pytest.mark.parametrize("u", [TETRA, GENERAL])
def test_monte_carlo_converges_to_rigorous_and_shows_sequential_off(u):
    n = 200_000
    d = pair_d(u)
    rng = np.random.default_rng(20240601)
    mc = pr.mc_closed_form(d, SD, n, rng)
    cov = pr.rigorous_closed_form(d, SD)
    _chi2_check(mc, cov, np.array(u), n)
    seq = pr.sequential(d, SD).sigma
    mc_sigma = np.sqrt(np.diag(mc.cov))
    off = np.abs(seq / mc_sigma - 1)
    assert off.max() > 0.3                       # sequential misses by > 30 % somewhere
    assert np.all(np.abs(np.sqrt(np.diag(cov)) / mc_sigma - 1) < 0.02)


def test_monte_carlo_network_least_squares():
    rng = np.random.default_rng(5)
    p = rng.uniform(0, 8000, size=(5, 3))
    p[:4] = sc.unknowns_to_coordinates(np.array(GENERAL))
    rec = [(f"M{b + 1}", f"M{a + 1}", float(np.linalg.norm(p[a] - p[b])), SD)
           for b in range(5) for a in range(b + 1, 5)]
    res = sc.calibrate(sc.observations(rec))
    n = 20_000
    mc = pr.mc_network(res, n, np.random.default_rng(9))
    f = sc.free_index(5)
    cov = res.covariance[np.ix_(f, f)]
    z = (np.diag(mc.cov) / np.diag(cov) - 1) / np.sqrt(2 / (n - 1))
    assert np.all(np.abs(z) < 5)


def test_gum_s1_additive_normal():
    # JCGM 101:2008 9.2.2 (oracles/gum_s1.json): Y = X1+X2+X3+X4, Xi ~ N(0, 1):
    # y = 0.0 (tol 0.005), u(y) = 2.0 (tol 0.005), symmetric 95 % interval +-3.92 (tol 0.01)
    model = lambda z: z.sum(axis=0, keepdims=True)  # noqa: E731
    mc = pr.monte_carlo(model, np.zeros(4), np.ones(4), 1_000_000, np.random.default_rng(1),
                        coverage=0.95)
    assert abs(mc.mean[0]) < 0.005
    assert abs(np.sqrt(mc.cov[0, 0]) - 2.0) < 0.005
    assert np.allclose(mc.interval[0], [-3.92, 3.92], atol=0.01)
    assert mc.generator == "PCG64"


def test_monte_carlo_is_reproducible_and_chunk_independent():
    d = pair_d(GENERAL)
    a = pr.mc_closed_form(d, SD, 30_000, np.random.default_rng(3), chunk=30_000)
    b = pr.mc_closed_form(d, SD, 30_000, np.random.default_rng(3), chunk=30_000)
    c = pr.mc_closed_form(d, SD, 30_000, np.random.default_rng(4), chunk=7_000)
    assert np.array_equal(a.cov, b.cov)
    assert np.allclose(a.cov, c.cov, atol=0.05 * np.max(np.diag(a.cov)))


@pytest.mark.parametrize("chunk", [7_000, 30_000])
def test_monte_carlo_moments_are_those_of_its_draws(chunk):
    # the reused buffers and the finiteness test by row sums give the moments of exactly the
    # draws rng.standard_normal((6, m)) chunk by chunk, failed trials left out
    d = pair_d((5000, 2500, 3700, 3200, 550, 0.02))
    n = 30_001
    mc = pr.mc_closed_form(d, SD, n, np.random.default_rng(8), chunk=chunk)
    rng = np.random.default_rng(8)
    ys = []
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        ys.append(sc.closed_form_4(rng.standard_normal((6, m)) * SD + d[:, None]))
    y = np.concatenate(ys, axis=1)
    y = y[:, np.all(np.isfinite(y), axis=0)]
    assert 0 < mc.n_valid == y.shape[1] < n
    assert np.allclose(mc.mean, y.mean(axis=1), rtol=0, atol=1e-9)
    assert np.allclose(mc.cov, np.cov(y), rtol=1e-9, atol=0)


def test_failed_trials_are_counted():
    # nearly coplanar M4 (z4 = 0.02 mm) with sigma 0.01 mm: many trials have no real root
    d = pair_d((5000, 2500, 3700, 3200, 550, 0.02))
    mc = pr.mc_closed_form(d, SD, 10_000, np.random.default_rng(0))
    assert 0 < mc.n_valid < mc.n


def test_propagate_summaries_and_disagreement():
    res = calib(TETRA)
    out, mc = pr.propagate(res, ("sequential", "rigorous"), mc_n=50_000, rng=np.random.default_rng(2))
    assert set(out) == {"sequential", "rigorous", "monte_carlo"}
    assert np.isclose(out["sequential"].variance_sum, 16.375 * SD**2)
    assert np.isclose(out["rigorous"].variance_sum, 28 / 3 * SD**2)
    assert np.isclose(out["rigorous"].inner_trace, res.inner_trace)
    assert abs(out["monte_carlo"].inner_trace / res.inner_trace - 1) < 0.03
    msgs = pr.disagreements(out["sequential"], out["rigorous"], res.names)
    assert msgs and "disagree" in msgs[0]
    tri, _ = pr.propagate(calib(TRI))
    assert pr.disagreements(tri["sequential"], tri["rigorous"], res.names) == []


def test_sequential_skipped_for_more_stations():
    p = np.vstack([sc.unknowns_to_coordinates(np.array(GENERAL)), [[4000, 4000, 6000]]])
    rec = [(f"M{b + 1}", f"M{a + 1}", float(np.linalg.norm(p[a] - p[b])), SD)
           for b in range(5) for a in range(b + 1, 5)]
    out, _ = pr.propagate(sc.calibrate(sc.observations(rec)))
    assert set(out) == {"rigorous"}


def test_split_monte_carlo_is_reproducible_per_seed_and_worker_count():
    # docs/performance.md: worker k draws from SeedSequence(seed).spawn(workers)[k]
    d = pair_d(GENERAL)
    a = pr.mc_closed_form(d, SD, 40_001, None, seed=11, workers=2)
    b = pr.mc_closed_form(d, SD, 40_001, None, seed=11, workers=2)
    c = pr.mc_closed_form(d, SD, 40_001, None, seed=11, workers=3)
    assert np.array_equal(a.mean, b.mean) and np.array_equal(a.cov, b.cov)
    assert not np.array_equal(a.cov, c.cov)  # another split is another sample ...
    assert a.n == 40_001 and a.n_valid == 40_001
    cov = pr.rigorous_closed_form(d, SD)     # ... of the same distribution
    for mc in (a, c):
        _chi2_check(mc, cov, np.array(GENERAL), mc.n_valid)


def _linear_model(z):  # module level: the split Monte Carlo pickles its model
    return z[:2] * np.array([[1.0], [3.0]]) + z[2:3]


def test_split_monte_carlo_pools_the_parts_exactly():
    # the pairwise combination of the parts equals the moments of all samples kept together
    model = _linear_model
    mc = pr.monte_carlo(model, np.array([1.0, 2.0, 3.0]), np.array([0.5, 1.0, 2.0]), 9_999, None,
                        seed=5, workers=3, chunk=1_000, coverage=0.9)
    parts = [pr._mc_part(model, np.array([1.0, 2.0, 3.0]), np.array([0.5, 1.0, 2.0]), c, q, 1_000, True)[3]
             for c, q in zip(pr.split_counts(9_999, 3), np.random.SeedSequence(5).spawn(3))]
    allv = np.concatenate(parts, axis=1)
    assert np.allclose(mc.mean, allv.mean(axis=1), rtol=0, atol=1e-12)
    assert np.allclose(mc.cov, np.cov(allv), rtol=1e-10, atol=0)
    assert np.allclose(mc.interval, np.quantile(allv, [0.05, 0.95], axis=1).T)


def test_split_monte_carlo_counts_failed_trials_and_needs_a_seed():
    from fieldcal.errors import InputError

    d = pair_d((5000, 2500, 3700, 3200, 550, 0.02))
    mc = pr.mc_closed_form(d, SD, 10_000, None, seed=0, workers=2)
    assert 0 < mc.n_valid < mc.n
    with pytest.raises(InputError):
        pr.mc_closed_form(d, SD, 10_000, None, workers=2)


def _failing_model(z):  # module level (pickled by the split Monte Carlo): no trial has a result
    return np.full((2, z.shape[1]), np.nan)


def _one_valid_model(z):  # only the very first trial of each part is finite
    y = np.full((2, z.shape[1]), np.nan)
    y[:, 0] = z[:2, 0]
    return y


@pytest.mark.parametrize(("model", "workers"), [(_failing_model, 1), (_failing_model, 2), (_one_valid_model, 1)])
def test_monte_carlo_where_every_trial_fails_says_so(model, workers):
    # a split Monte Carlo whose trials all failed raised a TypeError (exit 3); one process
    # returned a NaN mean and a zero covariance (and one valid trial has no covariance). Both
    # are now a geometry error (exit 2)
    from fieldcal.errors import GeometryError

    rng = np.random.default_rng(3) if workers == 1 else None
    with pytest.raises(GeometryError, match="had no real solution: no Monte Carlo uncertainty") as exc:
        pr.monte_carlo(model, np.zeros(3), np.ones(3), 500, rng, seed=3, workers=workers, chunk=1_000)
    assert exc.value.hint
