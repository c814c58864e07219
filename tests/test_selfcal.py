"""Self-calibration: closed form, least squares, datum, free network, unsolvable geometry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.core import selfcal as sc
from fieldcal.errors import GeometryError, InputError

SIGMA = 0.01  # mm, the paper's 10 um (sec. 4)

# Paper table 1 (mm): x2, x3, y3, x4, y4, z4
TETRA = (5000.0, 2500.0, 5000 * np.sqrt(3) / 2, 2500.0, 5000 * np.sqrt(3) / 6, 5000 * np.sqrt(2 / 3))
TRI = (5000.0, 0.0, 4330.127, 0.0, 0.0, 4082.483)
GENERAL = (5000.0, 2500.0, 3700.0, 3200.0, 5500.0, 3000.0)


def records_for(points, sigma=SIGMA, repeat=1, noise=None, rng=None):
    recs = []
    n = len(points)
    for b in range(n):
        for a in range(b + 1, n):
            d = float(np.linalg.norm(points[a] - points[b]))
            for _ in range(repeat):
                dn = d + (noise * rng.standard_normal() if noise else 0.0)
                recs.append((f"M{b + 1}", f"M{a + 1}", dn, sigma))
    return recs


def pair_d(u):
    x = sc.unknowns_to_coordinates(np.array(u))
    return np.array([np.linalg.norm(x[a] - x[b]) for a, b in sc.PAIRS_4]), x


@pytest.mark.parametrize("u", [TETRA, TRI, GENERAL])
def test_closed_form_recovers_paper_layouts(u):
    d, x = pair_d(u)
    assert np.allclose(sc.closed_form_4(d), u, atol=1e-9)
    res = sc.calibrate(sc.observations(records_for(x)))
    assert res.method == "closed-form"
    assert np.allclose(res.coordinates, x, atol=1e-9)
    assert np.allclose(res.residuals, 0, atol=1e-9)


@pytest.mark.parametrize("u", [TETRA, GENERAL])
def test_closed_form_and_least_squares_agree_on_exact_data(u):
    _, x = pair_d(u)
    cf = sc.calibrate(sc.observations(records_for(x)))
    ls = sc.calibrate(sc.observations(records_for(x, repeat=2)))      # repeats force LSQ
    assert ls.method.startswith("least-squares")
    assert np.allclose(ls.coordinates, cf.coordinates, atol=1e-9)
    # two repeats of each distance halve every variance
    assert np.allclose(ls.covariance * 2, cf.covariance, rtol=1e-9, atol=1e-16)


def _textbook_closed_form(d):
    """docs/methods.md §8 (paper eq. 4) written plainly: the oracle of the in-place kernel."""
    d21, d31, d32, d41, d42, d43 = d
    s21, s31, s41 = d21 * d21, d31 * d31, d41 * d41
    x2, inv2x2 = d21, 0.5 / d21
    x3 = (s21 + s31 - d32 * d32) * inv2x2
    with np.errstate(invalid="ignore", divide="ignore"):
        y3 = np.sqrt(s31 - x3 * x3)
        x4 = (s21 + s41 - d42 * d42) * inv2x2
        y4 = (s41 + s31 - d43 * d43 - 2.0 * x3 * x4) / (2.0 * y3)
        z4 = np.sqrt(s41 - x4 * x4 - y4 * y4)
    return np.stack((x2, x3, y3, x4, y4, z4))


@pytest.mark.parametrize("n", [1, 5, sc.CLOSED_FORM_BLOCK, 2 * sc.CLOSED_FORM_BLOCK + 3])
def test_closed_form_in_blocks_is_bit_for_bit_the_textbook_form(n):
    d, _ = pair_d(GENERAL)
    rng = np.random.default_rng(n)
    z = d[:, None] + rng.normal(0, 5.0, (6, n))
    z[:, ::4] = d[:, None] + rng.normal(0, 2000.0, (6, len(z[0, ::4])))   # many with no real root
    ref = _textbook_closed_form(z)
    assert np.isnan(ref).any() or n < 4
    assert np.array_equal(sc.closed_form_4(z), ref, equal_nan=True)
    out = np.full((6, n), 7.0)
    assert sc.closed_form_4(z, out=out) is out and np.array_equal(out, ref, equal_nan=True)
    assert np.array_equal(sc.closed_form_4(np.asfortranarray(z)), ref, equal_nan=True)  # any layout
    assert np.array_equal(sc.closed_form_4(d), _textbook_closed_form(d)) and sc.closed_form_4(d).shape == (6,)


def test_closed_form_jacobian_matches_finite_differences():
    d, _ = pair_d(GENERAL)
    j = sc.closed_form_jacobian(d)
    h = 1e-4
    num = np.stack([(sc.closed_form_4(d + h * e) - sc.closed_form_4(d - h * e)) / (2 * h)
                    for e in np.eye(6)], axis=1)
    assert np.allclose(j, num, atol=1e-6)


def test_lsq_covariance_equals_closed_form_jacobian_propagation():
    d, x = pair_d(GENERAL)
    res = sc.calibrate(sc.observations(records_for(x)))
    j = sc.closed_form_jacobian(d)
    idx = list(sc.UNKNOWN_INDEX_4)
    assert np.allclose(res.covariance[np.ix_(idx, idx)], j @ j.T * SIGMA**2, rtol=1e-9, atol=1e-18)


def random_network(seed, n):
    """n stations in a 10 m box, well spread, with a well-conditioned 3-2-1 datum."""
    rng = np.random.default_rng(seed)
    while True:
        p = rng.uniform(0, 10000, size=(n, 3))
        dmin = min(np.linalg.norm(p[a] - p[b]) for a in range(n) for b in range(a))
        try:
            xd, _ = sc.datum_321(p)
        except GeometryError:
            continue
        if dmin > 1500 and xd[2, 1] > 1500 and xd[3, 2] > 1500:
            return p


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(4, 8))
def test_recovers_random_network(seed, n):
    p = random_network(seed, n)
    res = sc.calibrate(sc.observations(records_for(p)))
    truth, mirrored = sc.datum_321(p)
    assert np.allclose(res.coordinates, truth, atol=1e-6)
    assert res.dof == n * (n - 1) // 2 - (3 * n - 6)
    # datum conventions: M1 origin, M2 on +x, M3 in xy with y > 0, M4 with z > 0
    c = res.coordinates
    assert np.all(c[0] == 0) and c[1, 0] > 0 and c[1, 1] == c[1, 2] == 0
    assert c[2, 1] > 0 and c[2, 2] == 0 and c[3, 2] > 0
    # the minimum-trace covariance is the S-transform of the datum covariance
    assert np.isclose(res.inner_trace, np.trace(sc.to_inner_constraint(res.covariance, c)), rtol=1e-8)
    assert res.inner_trace < res.variance_sum


def test_noisy_network_recovered_within_uncertainty():
    rng = np.random.default_rng(7)
    p = random_network(11, 7)
    res = sc.calibrate(sc.observations(records_for(p, noise=SIGMA, rng=rng)))
    truth, _ = sc.datum_321(p)
    err = (res.coordinates - truth).reshape(-1)
    f = sc.free_index(7)
    # chi-square of the coordinate error against the covariance, 15 dof: < 99.99 % quantile
    chi2 = err[f] @ np.linalg.solve(res.covariance[np.ix_(f, f)], err[f])
    assert chi2 < 44.3
    assert 0.3 < res.s0 < 2.0


def test_free_network_fits_reference():
    p = random_network(3, 6)
    res = sc.calibrate(sc.observations(records_for(p)), reference=p)
    assert np.allclose(res.free_coordinates, p, atol=1e-6)
    assert np.isclose(np.trace(res.free_covariance), res.inner_trace)


def test_natural_station_order():
    obs = sc.observations([("M10", "M2", 1.0, 0.1), ("M9", "M1", 1.0, 0.1)])
    assert obs.names == ("M1", "M2", "M9", "M10")


def test_coplanar_stations_are_named():
    x = np.array([[0, 0, 0], [5000, 0, 0], [0, 4000, 0], [3000, 3000, 0.0]])
    with pytest.raises(GeometryError, match="M1, M2, M3, M4 are coplanar"):
        sc.calibrate(sc.observations(records_for(x)))


def test_collinear_datum_stations_are_named():
    x = np.array([[0, 0, 0], [5000, 0, 0], [2000, 0, 0], [0, 0, 3000.0]])
    with pytest.raises(GeometryError, match="M1, M2, M3 are collinear"):
        sc.calibrate(sc.observations(records_for(x)))


def test_triangle_inequality_violation():
    rec = records_for(pair_d(TRI)[1])
    rec = [(a, b, (12000.0 if (a, b) == ("M2", "M3") else d), s) for a, b, d, s in rec]
    with pytest.raises(GeometryError, match="triangle inequality"):
        sc.calibrate(sc.observations(rec))


def test_negative_root_for_m4_beyond_noise():
    rec = records_for(pair_d(TRI)[1])
    rec = [(a, b, (9000.0 if (a, b) == ("M1", "M4") else d), s) for a, b, d, s in rec]
    with pytest.raises(GeometryError, match="no real position of M4"):
        sc.calibrate(sc.observations(rec))


def test_missing_pair_named():
    rec = [r for r in records_for(pair_d(TRI)[1]) if (r[0], r[1]) != ("M1", "M3")]
    with pytest.raises(GeometryError, match="missing M1-M3"):
        sc.calibrate(sc.observations(rec))


def test_station_with_too_few_links():
    p = random_network(5, 5)
    rec = [r for r in records_for(p) if not (r[1] == "M5" and r[0] in ("M1", "M2"))]
    with pytest.raises(GeometryError, match="cannot place station.*M5"):
        sc.calibrate(sc.observations(rec))


@pytest.mark.parametrize("rec, msg", [
    ([("M1", "M1", 5.0, 0.1)], "itself"),
    ([("M1", "M2", -5.0, 0.1)], "positive"),
    ([("M1", "M2", 5.0, None)], "no sigma"),
    ([("M1", "M2", 5.0, 0.0)], "sigma"),
])
def test_bad_observations(rec, msg):
    with pytest.raises(InputError, match=msg):
        sc.observations(rec)


def test_three_stations_refused():
    x = np.array([[0, 0, 0], [5000, 0, 0], [0, 4000, 0.0]])
    with pytest.raises(GeometryError, match="at least 4 stations"):
        sc.calibrate(sc.observations(records_for(x)))


def test_datum_321_mirror():
    x = sc.unknowns_to_coordinates(np.array(GENERAL))
    x[3, 2] *= -1
    out, mirrored = sc.datum_321(x)
    assert mirrored and out[3, 2] > 0


def test_batch_least_squares_matches_single_solve():
    rng = np.random.default_rng(2)
    p = random_network(9, 6)
    obs = sc.observations(records_for(p))
    res = sc.calibrate(obs)
    noisy = obs.d + SIGMA * rng.standard_normal((3, len(obs.d)))
    batch = sc.batch_least_squares(res.coordinates, obs, noisy)
    for k in range(3):
        o = sc.DistanceObservations(obs.names, obs.i, obs.j, noisy[k], obs.sigma, obs.where)
        single = sc.calibrate(o)
        assert np.allclose(batch[k], single.coordinates.reshape(-1), atol=1e-9)


def test_network_without_a_pair_among_the_first_four_is_solved():
    """6 stations, M3-M4 not measured: the start comes from another complete four, and the
    result is still in the 3-2-1 datum of M1..M4 (exact data: exact result)."""
    import itertools

    from fieldcal.core.selfcal import calibrate, observations

    P = np.array([[0, 0, 0], [5000, 0, 0], [2500, 4300, 0], [2400, 1400, 4000], [5200, 4100, 3000],
                  [-500, 3000, 2500]], float)
    names = [f"M{k + 1}" for k in range(6)]
    rec = [(names[a], names[b], float(np.linalg.norm(P[a] - P[b])), 0.01)
           for a, b in itertools.combinations(range(6), 2) if (a, b) != (2, 3)]
    r = calibrate(observations(rec))
    assert np.abs(r.coordinates - P).max() < 1e-6
