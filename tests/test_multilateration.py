"""Target multilateration (paper eq. 1) against the Wolf (1979) network and known truths."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal.core import multilateration as ml
from fieldcal.errors import GeometryError, InputError

# Wolf H. (1979) Ausgleichungsrechnung II p. 87, via Krumm, Geodetic Network Adjustment
# Examples rev 3.5 (2020) / GNU Gama test Wolf_3D_Distance_fix (oracles/multilateration.json).
# Stations and distances in m there; here in mm. sigma 10 mm each.
WOLF_STATIONS = np.array([[1200, 900, 900], [900, 600, 900], [600, 900, 900], [900, 1200, 900]]) * 1000.0
WOLF_D = np.array([499.99, 500.0, 500.01, 500.02]) * 1000.0
WOLF_P = np.array([900.0166669999984, 899.9833333333316, 1300.006249412973]) * 1000.0
WOLF_COV = np.array([[138.8917, -1.1e-07, -0.0037038],
                     [-1.1e-07, 138.8917, 0.0037038],
                     [-0.0037038, 0.0037038, 39.0621]])         # mm^2, "cov_mm2_numpy"
WOLF_STD = np.array([11.785, 11.785, 6.25])                      # mm
WOLF_RESID = np.array([5.0, -5.0, 5.0, -5.0])                    # mm, adjusted - observed


def test_wolf_1979_network():
    fix = ml.locate(WOLF_STATIONS, WOLF_D, 10.0, x0=np.array([900, 900, 1300]) * 1000.0)
    assert np.allclose(fix.position, WOLF_P, atol=1e-6)
    assert np.allclose(fix.residuals, WOLF_RESID, atol=2e-4)     # oracle rounds to 0.1 um
    assert np.allclose(fix.covariance, WOLF_COV, atol=1e-4)
    assert np.allclose(fix.sigma, WOLF_STD, atol=5e-4)
    assert fix.dof == 1
    assert fix.s0 == pytest.approx(1.0, abs=1e-6)                # vTPv = 1, dof 1
    assert np.sum((fix.residuals / 10.0) ** 2) == pytest.approx(1.0, abs=1e-6)


def test_wolf_without_start_uses_side():
    # the four Wolf stations are coplanar (z = 900 m): the side picks the upper solution
    fix = ml.locate(WOLF_STATIONS, WOLF_D, 10.0)
    assert fix.mirror and np.allclose(fix.position, WOLF_P, atol=1e-6)
    low = ml.locate(WOLF_STATIONS, WOLF_D, 10.0, side=[0, 0, -1])
    assert low.position[2] < 900_000


def test_three_stations_mirror_resolved_by_side():
    st3 = np.array([[0, 0, 0], [5000, 0, 0], [1000, 4000, 0.0]])
    t = np.array([2000.0, 1500.0, 2500.0])
    d = np.linalg.norm(st3 - t, axis=1)
    up = ml.locate(st3, d, 0.01, side=[0, 0, 1])
    down = ml.locate(st3, d, 0.01, side=[0, 0, -1])
    assert np.allclose(up.position, t, atol=1e-9)
    assert np.allclose(down.position, t * [1, 1, -1], atol=1e-9)
    assert up.dof == 0 and np.isnan(up.s0)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(4, 8))
def test_random_target_recovered(seed, n):
    rng = np.random.default_rng(seed)
    stations = rng.uniform(-5000, 5000, size=(n, 3))
    t = rng.uniform(-3000, 3000, size=3)
    d = np.linalg.norm(stations - t, axis=1)
    if np.linalg.svd(stations - stations.mean(0), compute_uv=False)[2] < 500 or d.min() < 200:
        return
    fix = ml.locate(stations, d, 0.01)
    assert np.allclose(fix.position, t, atol=1e-6)


def test_station_gain_matches_finite_differences():
    rng = np.random.default_rng(1)
    stations = rng.uniform(-5000, 5000, size=(5, 3))
    t = np.array([100.0, 200.0, 300.0])
    d = np.linalg.norm(stations - t, axis=1)   # consistent data: the gain is exact to first order
    sig = np.full(5, 0.01)
    base = ml.locate(stations, d, sig)
    diff = base.position - stations
    a = diff / np.linalg.norm(diff, axis=1)[:, None]
    k = ml.station_gain(a, 1 / sig**2, base.covariance_distances)
    h = 1e-3
    num = np.zeros((3, 15))
    for c in range(15):
        s1 = stations.copy().reshape(-1)
        s2 = s1.copy()
        s1[c] += h
        s2[c] -= h
        num[:, c] = (ml.locate(s1.reshape(5, 3), d, sig).position
                     - ml.locate(s2.reshape(5, 3), d, sig).position) / (2 * h)
    assert np.allclose(k, num, atol=1e-6)


def test_station_covariance_adds():
    rng = np.random.default_rng(4)
    stations = rng.uniform(-5000, 5000, size=(4, 3))
    t = np.zeros(3)
    d = np.linalg.norm(stations - t, axis=1)
    cs = np.eye(12) * 0.02**2
    fix = ml.locate(stations, d, 0.01, station_covariance=cs)
    assert np.allclose(fix.covariance, fix.covariance_distances + fix.covariance_stations)
    assert np.all(np.diag(fix.covariance_stations) > 0)
    batch = ml.target_covariances(stations, t[None], 0.01, cs)
    assert np.allclose(batch[0], fix.covariance, rtol=1e-9)


def test_errors():
    with pytest.raises(GeometryError, match="at least 3"):
        ml.locate(WOLF_STATIONS[:2], WOLF_D[:2], 10.0)
    collinear = np.array([[0, 0, 0], [1000, 0, 0], [2000, 0, 0.0]])
    with pytest.raises(GeometryError, match="collinear"):
        ml.locate(collinear, [500.0, 700.0, 1600.0], 0.01)
    st3 = np.array([[0, 0, 0], [5000, 0, 0], [0, 5000, 0.0]])
    with pytest.raises(GeometryError, match="do not meet"):
        ml.locate(st3, [100.0, 100.0, 100.0], 0.01)
    with pytest.raises(InputError):
        ml.locate(st3, [100.0, -1.0, 100.0], 0.01)
