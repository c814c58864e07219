"""First-order chain covariances (fieldcal.core.chains) against seeded Monte Carlo (JCGM 101).

Each test simulates the chain itself: readings drawn from the instrument model, the same core
functions (frame from a level and TB1/TB2, best fit, mean of rounds), many trials; the sample
covariance must agree with the first-order one within sampling error. The comparison whitens
the samples with the predicted covariance: the whitened sample covariance of N trials has
entries within a few sqrt(2/N) of the identity.
"""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fieldcal.app.seedhall import CHECK_POINTS_MM, DIRECTION_POINTS_MM, INNER_ERS_MM, ORIGIN_M_MM, OUTER_ERS_MM
from fieldcal.core import chains as ch
from fieldcal.core.bestfit import fit
from fieldcal.core.frames import frame_from_level_and_points
from fieldcal.core.instrument import ARCSEC, SHIPPED_MODELS
from fieldcal.core.transforms import Transform
from fieldcal.core.uncertainty import draw_level, draw_readings

MODEL = replace(SHIPPED_MODELS["leica-at500"], sigma_level_rad=1.0 * ARCSEC)
TRUTH = {**DIRECTION_POINTS_MM, **OUTER_ERS_MM, **INNER_ERS_MM, **CHECK_POINTS_MM}
OUTER = list(OUTER_ERS_MM)
INNER = list(INNER_ERS_MM)
ROUNDS = 3
N_MC = 2000


def station(position, zxy_deg):
    """T_station_from_assembly for a pose given as T_assembly_from_station (site convention)."""
    return Transform.from_euler("ZXY", np.radians(zxy_deg), position).inverse()


def true_in(T_station, names):
    return {n: T_station.apply(np.array(TRUTH[n], dtype=float)) for n in names}


def true_up(T_station):
    return T_station.apply_vectors([0.0, 0.0, 1.0])


def draw_rounds(rng, T_station, names):
    truth = np.array([true_in(T_station, names)[n] for n in names])
    return [dict(zip(names, draw_readings(truth, MODEL, rng))) for _ in range(ROUNDS)]


def assert_agrees(samples, predicted_cov, truth=None):
    """Sample covariance of ``samples`` (N, k) against ``predicted_cov`` (k, k); bias too."""
    n, k = samples.shape
    L = np.linalg.cholesky(predicted_cov)
    centre = samples.mean(axis=0)
    z = np.linalg.solve(L, (samples - centre).T).T
    W = z.T @ z / (n - 1)
    tol = 5.0 * np.sqrt(2.0 / n)
    assert np.abs(W - np.eye(k)).max() < tol, np.abs(W - np.eye(k)).max()
    if truth is not None:
        b = np.linalg.solve(L, centre - truth)
        # n * |b|^2 ~ chi2_k for an unbiased chain
        assert n * b @ b < k + 6 * np.sqrt(2 * k), n * b @ b


# the seed hall's stations (templates/site-seed-hall.yaml), tilted a little where it says so
T_OUT = station([3000.0, -4200.0, 3200.0], [30.0, 0.0, 0.0])
T_IN1 = station([3600.0, 150.0, 3900.0], [37.0, 0.02, -0.015])
T_IN2 = station([3300.0, 0.0, 3900.0], [-20.0, 0.3, 0.1])
T_A = station([2300.0, 300.0, 3900.0], [75.0, 0.01, 0.02])
T_B = station([4700.0, -300.0, 3900.0], [140.0, 0.012, -0.008])


def test_shot_covariance_matches_monte_carlo():
    rng = np.random.default_rng(11)
    p = true_in(T_OUT, ["ERS3"])["ERS3"]
    samples = draw_readings(np.tile(p, (20000, 1)), MODEL, rng)
    assert_agrees(samples, ch.shot_covariance(MODEL, p)[0], truth=p)
    # the ellipsoid is flat along the line of sight: distance is better than the angles
    w = np.linalg.eigvalsh(ch.shot_covariance(MODEL, p)[0])
    assert w[0] < 0.5 * w[1]


def test_level_reading_matches_monte_carlo():
    rng = np.random.default_rng(12)
    u = true_up(T_IN2)
    samples = np.array([draw_level(u, MODEL, rng) for _ in range(20000)])
    lv = ch.level(MODEL, u, "lv")
    # the up vector's covariance is of rank 2: compare in the plane perpendicular to it
    basis = lv.sens["lv"] / MODEL.sigma_level_rad
    assert_agrees((samples - u) @ basis, np.eye(2) * MODEL.sigma_level_rad ** 2, truth=np.zeros(2))


def external_chain(rounds, up_reading):
    up = ch.level(MODEL, up_reading, "level/OUT")
    lin = ch.measured_rounds(MODEL, rounds, ["TB1", "TB2", *OUTER], "OUT")
    return ch.level_frame_field(up, lin, "TB1", "TB2", OUTER, ORIGIN_M_MM)


def external_mc(rng, T_station=T_OUT, names=OUTER):
    u = draw_level(true_up(T_station), MODEL, rng)
    rounds = draw_rounds(rng, T_station, ["TB1", "TB2", *names])
    per_round = [frame_from_level_and_points(u, r["TB1"], r["TB2"], ORIGIN_M_MM).transform.apply(
        np.array([r[n] for n in names])) for r in rounds]
    return np.mean(per_round, axis=0).reshape(-1)


def test_external_field_matches_monte_carlo():
    rng = np.random.default_rng(13)
    rounds = draw_rounds(rng, T_OUT, ["TB1", "TB2", *OUTER])
    field = external_chain(rounds, true_up(T_OUT))
    cov = ch.joint_covariance(field, OUTER)
    samples = np.array([external_mc(rng) for _ in range(N_MC)])
    assert_agrees(samples, cov, truth=np.concatenate([TRUTH[n] for n in OUTER]))
    with pytest.raises(AssertionError):  # the comparison can fail: 30 % off is caught
        assert_agrees(samples, 1.3 * cov)
    # the level's share: a 1 arcsec tilt moves a point 4 m from M by about 0.02 mm
    no_level = ch.level_frame_field(ch.level(replace(MODEL, sigma_level_rad=0.0), true_up(T_OUT), "lv"),
                                    ch.measured_rounds(MODEL, rounds, ["TB1", "TB2", *OUTER], "OUT"),
                                    "TB1", "TB2", OUTER, ORIGIN_M_MM)
    assert np.trace(cov) > np.trace(ch.joint_covariance(no_level, OUTER))


def test_method_two_matches_monte_carlo():
    rng = np.random.default_rng(14)
    rounds = draw_rounds(rng, T_IN2, ["TB1", "TB2", *INNER])
    up = ch.level(MODEL, true_up(T_IN2), "level/IN")
    field = ch.level_frame_field(up, ch.measured_rounds(MODEL, rounds, ["TB1", "TB2", *INNER], "IN"),
                                 "TB1", "TB2", INNER, ORIGIN_M_MM)
    samples = np.array([external_mc(rng, T_IN2, INNER) for _ in range(N_MC)])
    assert_agrees(samples, ch.joint_covariance(field, INNER), truth=np.concatenate([TRUTH[n] for n in INNER]))


def test_best_fit_pose_and_method_one_match_monte_carlo():
    """Method 1: the external field (with its covariance) -> best fit per round -> mean."""
    rng = np.random.default_rng(15)
    ext = external_chain(draw_rounds(rng, T_OUT, ["TB1", "TB2", *OUTER]), true_up(T_OUT))
    ext_values = {n: ext[n].value for n in OUTER}
    nominal = ch.field_points(ext_values, OUTER, ch.joint_covariance(ext, OUTER), "field:external")
    rounds = draw_rounds(rng, T_IN1, OUTER + INNER)
    lin = ch.measured_rounds(MODEL, rounds, OUTER + INNER, "IN")
    inner, poses = ch.fitted_field(lin, nominal, OUTER, INNER)
    T_true = T_IN1.inverse()

    def trial():
        ext_pts = external_mc(rng).reshape(-1, 3)
        pts, pose = [], []
        for r in draw_rounds(rng, T_IN1, OUTER + INNER):
            res = fit(OUTER, np.array([r[n] for n in OUTER]), ext_pts)
            pts.append(res.transform.apply(np.array([r[n] for n in INNER])))
            if len(pose) == 0:
                pose = np.concatenate([res.transform.t, ch._rotvec(res.transform.R @ T_true.R.T)])
        return np.mean(pts, axis=0).reshape(-1), pose

    out = [trial() for _ in range(N_MC)]
    assert_agrees(np.array([o[0] for o in out]), ch.joint_covariance(inner, INNER),
                  truth=np.concatenate([TRUTH[n] for n in INNER]))
    pose_samples = np.array([o[1] for o in out])
    assert_agrees(pose_samples, ch.pose_covariance(poses[0]),
                  truth=np.concatenate([T_true.t, np.zeros(3)]))


def test_method_three_matches_monte_carlo():
    rng = np.random.default_rng(16)
    ra = draw_rounds(rng, T_A, INNER + ["TB1"])
    rb = draw_rounds(rng, T_B, INNER + ["TB2"])
    up = ch.level(MODEL, true_up(T_B), "level/B")
    field = ch.two_station_field(up, ch.measured_rounds(MODEL, ra, INNER + ["TB1"], "A"),
                                 ch.measured_rounds(MODEL, rb, INNER + ["TB2"], "B"),
                                 INNER, "TB1", "TB2", INNER, ORIGIN_M_MM)

    def trial():
        u = draw_level(true_up(T_B), MODEL, rng)
        pts = []
        for a, b in zip(draw_rounds(rng, T_A, INNER + ["TB1"]), draw_rounds(rng, T_B, INNER + ["TB2"])):
            T_b_from_a = fit(INNER, np.array([a[n] for n in INNER]), np.array([b[n] for n in INNER])).transform
            fr = frame_from_level_and_points(u, T_b_from_a.apply(a["TB1"]), b["TB2"], ORIGIN_M_MM)
            pts.append(fr.transform.apply(np.array([b[n] for n in INNER])))
        return np.mean(pts, axis=0).reshape(-1)

    samples = np.array([trial() for _ in range(N_MC)])
    cov = ch.joint_covariance(field, INNER)
    assert_agrees(samples, cov, truth=np.concatenate([TRUTH[n] for n in INNER]))


def test_linear_algebra_of_sources():
    a = ch.Linear([1.0, 2.0], {"s": [[1.0], [0.0]]})
    b = ch.Linear([3.0], {"s": [[2.0]], "t": [[1.0]]})
    s = ch.stack([a, b])
    assert np.allclose(s.cov(), [[1, 0, 2], [0, 0, 0], [2, 0, 5]])
    assert np.allclose(ch.cross_cov(a, b), [[2.0], [0.0]])
    m = ch.mean([ch.Linear([0.0], {"u": [[1.0]]}), ch.Linear([0.0], {"v": [[1.0]]})])
    assert m.cov()[0, 0] == pytest.approx(0.5)
    back = ch.Linear.from_json(s.to_json())
    assert np.allclose(back.cov(), s.cov())
    q = ch.from_covariance([0.0, 0.0], [[4.0, 1.0], [1.0, 2.0]], "f")
    assert np.allclose(q.cov(), [[4.0, 1.0], [1.0, 2.0]])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       st.floats(0.0, 3.0))
def test_rotvec_log_map_matches_scipy(axis, angle):
    # the numpy log map equals scipy's as_rotvec for angles below pi, down to micro-radians
    from scipy.spatial.transform import Rotation

    from fieldcal.core.chains import _rotvec

    ax = np.asarray(axis)
    assume(np.linalg.norm(ax) > 1e-3)
    for a in (angle, angle * 1e-6, angle * 1e-12):
        w = ax / np.linalg.norm(ax) * a
        R = Rotation.from_rotvec(w).as_matrix()
        assert np.allclose(_rotvec(R), Rotation.from_matrix(R).as_rotvec(), rtol=1e-9, atol=1e-15)


def test_a_best_fit_is_kept_per_exact_inputs():
    """The chain asks for one fit several times (docs/uncertainty.md): the same inputs give the
    very same result and pose Jacobian, other inputs (a last digit, another exclusion) their own."""
    rng = np.random.default_rng(21)
    rounds = draw_rounds(rng, T_IN1, OUTER + INNER)
    lin = ch.measured_rounds(MODEL, rounds, OUTER + INNER, "IN")
    nominal = {n: ch.exact(TRUTH[n]) for n in OUTER}
    args = ([lin[0][n] for n in OUTER], [nominal[n] for n in OUTER], [lin[0][n] for n in INNER], OUTER)
    (pts_a, pose_a), (pts_b, pose_b) = ch.fitted_points(*args), ch.fitted_points(*args)
    assert all(np.array_equal(a.matrix(), b.matrix()) and np.array_equal(a.value, b.value)
               for a, b in zip([*pts_a, pose_a], [*pts_b, pose_b]))
    res = ch.fit_residuals(args[0], args[1], OUTER)
    assert np.array_equal(res.value, fit(OUTER, np.array([lin[0][n].value for n in OUTER]),
                                         np.array([TRUTH[n] for n in OUTER])).residuals.ravel())
    moved = [ch.Linear(q.value + [1e-9, 0.0, 0.0], {"m": q.matrix()}) for q in args[0]]
    other = ch.fit_residuals(moved, args[1], OUTER)
    assert not np.array_equal(other.value, res.value)
    excl = ch.fit_residuals(args[0], args[1], OUTER, exclude=[OUTER[0]])
    assert not np.allclose(excl.value, res.value)
    res.value[:] = 0.0  # a caller's own copy: the kept fit is not changed by it
    assert np.any(ch.fit_residuals(args[0], args[1], OUTER).value)
