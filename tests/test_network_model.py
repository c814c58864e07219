"""The observation model's Jacobians against finite differences, and the exact inversion of
Cartesian station-frame coordinates to Hz, V, D (docs/network.md, "Model")."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal.core.network.model import (
    LEVELLED,
    SIX_DOF,
    State,
    StationSpec,
    apply_station_step,
    exp_so3,
    level_model,
    rot_z,
    shot_model,
    to_hvd,
)
from fieldcal.core.uncertainty import from_spherical


def _state(kind, seed):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-8000, 8000, (6, 3))
    R_lev = exp_so3(np.r_[rng.normal(0, 1e-3, 2), 0.0]) if kind == LEVELLED else np.eye(3)
    theta = rng.uniform(-3, 3)
    R = rot_z(theta) @ R_lev if kind == LEVELLED else exp_so3(rng.normal(0, 0.5, 3))
    st_ = State(pts, rng.normal(0, 500, (1, 3)), R[None], np.array([theta]), R_lev[None], np.array([3e-6]))
    return st_


def _predict(state, spec):
    n = len(state.points)
    l, _, _ = shot_model(state, np.zeros(n, int), np.arange(n), np.zeros((n, 3)), np.array([spec.n_rot]),
                         np.array([spec.range_scale]))
    return -l      # observed = 0, so -l = computed


def test_shot_jacobians_match_finite_differences():
    for kind in (SIX_DOF, LEVELLED):
        spec = StationSpec("S", kind, np.array([0, 0, 1.0]), 0.0, True)
        state = _state(kind, 3)
        n = len(state.points)
        _, Jp, Js = shot_model(state, np.zeros(n, int), np.arange(n), np.zeros((n, 3)), np.array([spec.n_rot]),
                               np.array([True]))
        base = _predict(state, spec)
        h = 1e-4
        for a in range(3):       # point coordinates
            s2 = state.copy()
            s2.points[:, a] += h
            num = (_predict(s2, spec) - base) / h
            num[:, 0] = np.angle(np.exp(1j * num[:, 0] * h)) / h
            assert np.allclose(num, Jp[:, :, a], rtol=1e-4, atol=1e-9), (kind, a)
        for k in range(spec.width):  # station parameters, central differences
            hk = 1e-3 if k < 3 else 1e-7 if k == spec.width - 1 else 1e-6
            preds = []
            for sign in (1, -1):
                step = np.zeros(spec.width)
                step[k] = sign * hk
                s2 = state.copy()
                apply_station_step(s2, 0, spec, step)
                preds.append(_predict(s2, spec))
            num = (preds[0] - preds[1]) / (2 * hk)
            col = k if k < 3 + spec.n_rot else 6 if kind == SIX_DOF else 4
            assert np.allclose(num, Js[:, :, col], rtol=1e-3, atol=1e-6), (kind, k)


def test_level_pseudo_observation_jacobian():
    rng = np.random.default_rng(1)
    up = np.r_[rng.normal(0, 1e-3, 2), 1.0]
    up /= np.linalg.norm(up)
    spec = StationSpec("S", "level-observed", up, 1e-6)
    state = State(np.zeros((1, 3)), np.zeros((1, 3)), exp_so3(rng.normal(0, 1e-2, 3))[None], np.zeros(1),
                  np.eye(3)[None], np.zeros(1))
    l0, J = level_model(state, 0, spec)
    for k in range(3):
        s2 = state.copy()
        d = np.zeros(6)
        d[3 + k] = 1e-8
        apply_station_step(s2, 0, spec, np.r_[d, 0.0][:spec.width])
        l1, _ = level_model(s2, 0, spec)
        assert np.allclose(-(l1 - l0) / 1e-8, J[:, k], rtol=1e-4, atol=1e-7)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-30000, 30000), min_size=3, max_size=3).filter(lambda v: np.hypot(v[0], v[1]) > 1.0))
def test_cartesian_station_coordinates_invert_exactly_to_hz_v_d(xyz):
    p = np.array([xyz], float)
    back = from_spherical(to_hvd(p))
    assert np.abs(back - p).max() <= 1e-9 * max(1.0, np.abs(p).max())
