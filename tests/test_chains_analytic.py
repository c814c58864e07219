"""The closed-form Jacobians of the chain blocks against finite differences (fieldcal.core.chains_fd).

Two references: the differences a run used to take (relative step 1e-7, fieldcal.core.chains
jacobian), good to about 1e-7 of the largest sensitivity at metre coordinates; and a
Richardson-extrapolated central difference (steps h and h/2, truncation O(h^4)), good to
about 1e-10, which the closed forms must meet. Random geometries: stations anywhere, any
rotation, noisy correspondences, 3 to 9 points, weights, exclusions, a level, locked degrees
of freedom (the truth then obeys the locks, as a real locked fit's does).
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.core import chains as ch
from fieldcal.core import chains_fd as fd
from fieldcal.core.bestfit import _matrix_xyz, fit
from fieldcal.core.fit_sensitivity import pose_jacobian
from fieldcal.core.frames import frame_from_level_and_points, frame_points_jacobian
from fieldcal.core.instrument import SHIPPED_MODELS
from fieldcal.core.transforms import rotation_about, rotation_aligning

MODEL = SHIPPED_MODELS["leica-at500"]
FREE = {
    "rigid": ("tx", "ty", "tz", "rx", "ry", "rz"),
    "similarity": ("tx", "ty", "tz", "rx", "ry", "rz", "s"),
    "rotation only": ("rx", "ry", "rz"),
    "locked rx ry": ("tx", "ty", "tz", "rz"),
    "locked ry": ("tx", "ty", "tz", "rx", "rz", "s"),
}
LEVEL_FREE = {"level": ("tx", "ty", "tz", "rz"), "level + scale": ("tx", "ty", "tz", "rz", "s"),
              "level, rz locked": ("tx", "ty", "tz")}


def richardson(fn, x, h_rel=1e-4):
    """Central differences at h and h/2, extrapolated: (4 D(h/2) - D(h)) / 3 per column."""
    x = np.asarray(x, dtype=float)
    y0 = np.asarray(fn(x)).reshape(-1)
    J = np.empty((len(y0), len(x)))
    for j in range(len(x)):
        h = h_rel * max(1.0, abs(x[j]))
        cols = []
        for step in (h, h / 2):
            xp, xm = x.copy(), x.copy()
            xp[j] += step
            xm[j] -= step
            cols.append((np.asarray(fn(xp)).reshape(-1) - np.asarray(fn(xm)).reshape(-1)) / (2 * step))
        J[:, j] = (4 * cols[1] - cols[0]) / 3
    return J


def pose_fn(names, n, up, kw):
    R0 = {}

    def pose(x):
        u = x[6 * n:] if up is not None else None
        T = fit(names, x[:3 * n].reshape(n, 3), x[3 * n:6 * n].reshape(n, 3), up=u, **kw).transform
        if "R" not in R0:
            R0["R"] = T.R.copy()
        return np.concatenate([T.t, ch._rotvec(T.R @ R0["R"].T), [T.scale]])

    return pose


def geometry(seed: int, n: int, free, level: bool):
    """Measured (station) and nominal (target) points whose truth obeys the locked DOF."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-4000.0, 4000.0, (n, 3))
    ang = {k: rng.uniform(-np.pi, np.pi) if k in free else 0.0 for k in ("rx", "ry", "rz")}
    R = _matrix_xyz(ang["rx"], ang["ry"], ang["rz"]) if not {"rx", "ry", "rz"} <= set(free) else \
        rotation_about(rng.normal(size=3), rng.uniform(0, np.pi))
    up = None
    if level:
        up = np.array([0.0, 0.0, 1.0]) + rng.normal(size=3) * 2e-3
        R = R @ rotation_aligning(up / np.linalg.norm(up), [0.0, 0.0, 1.0])
    t = np.array([rng.uniform(-6000, 6000) if "t" + c in free else 0.0 for c in "xyz"])
    s = 1.0 + rng.normal() * 1e-4 if "s" in free else 1.0
    b = s * a @ R.T + t + rng.normal(size=(n, 3)) * 0.05
    return a, b, up, rng


CASES = [(k, v, False) for k, v in FREE.items()] + [(k, v, True) for k, v in LEVEL_FREE.items()]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(CASES), st.integers(3, 9), st.integers(0, 2 ** 32 - 1), st.booleans(), st.booleans())
def test_pose_jacobian_matches_finite_differences(case, n, seed, exclude_one, weighted):
    label, free, level = case
    a, b, up, rng = geometry(seed, n, free, level)
    names = [f"P{i}" for i in range(n)]
    kw = {"free": free}
    if exclude_one and n > 3:
        kw["exclude"] = ("P1",)
    if weighted:
        kw["weights"] = rng.uniform(0.5, 2.0, n)
    res = fit(names, a, b, up=up, **kw)
    Ja = pose_jacobian(res, a, b, weights=kw.get("weights"), up=up)
    x = np.concatenate([a.ravel(), b.ravel()] + ([up] if level else []))
    pose = pose_fn(names, n, up, kw)
    pose(x)
    # a locked fit is an iterative least-squares solve, converged to about 1e-12 of the
    # coordinates: small steps would difference its convergence noise, so larger ones
    locked_lm = not ({"tx", "ty", "tz", "rz"} <= set(free) if level else {"rx", "ry", "rz"} <= set(free))
    h_rel = 1e-3 if locked_lm else 1e-4
    Jr = richardson(pose, x, h_rel=h_rel)
    # an ill-conditioned set (nearly collinear: random 3 to 9 points can be) has large higher
    # derivatives, and the differences converge only to about 1e-7 there
    sv = np.linalg.svd(a - a.mean(axis=0), compute_uv=False)
    tol = 1e-5 if locked_lm else 1e-6 if sv[1] < 0.2 * sv[0] else 1e-8
    scale = max(1.0, np.abs(Jr).max())
    err = np.abs(Ja - Jr).max()
    if err > tol * scale:
        # the differences of some random sets are noise-limited at this step (the fit's own
        # rounding over 2h: 3 points, rigid, weighted, seed 7125 gives 7e-8 at h = 1e-4, 1.4e-8
        # at 3e-4, 1e-8 at 1e-3): a four times larger step then; a wrong closed form is off
        # at every step
        err = min(err, np.abs(Ja - richardson(pose, x, h_rel=4 * h_rel)).max())
    assert err <= tol * scale, (label, err / scale)
    if "exclude" in kw:  # an excluded point moves nothing
        assert not np.any(Ja[:, 3:6]) and not np.any(Ja[:, 3 * n + 3:3 * n + 6])


def test_the_old_step_agrees_and_the_closed_form_is_nearer_the_limit():
    # the run's former differences (relative step 1e-7) agree to their own accuracy; the closed
    # form agrees with the extrapolated differences far better than they do
    a, b, _, _ = geometry(7, 6, FREE["rigid"], False)
    names = [f"P{i}" for i in range(6)]
    res = fit(names, a, b, free=FREE["rigid"])
    Ja = pose_jacobian(res, a, b)
    Jold = fd.pose_jacobian_fd(names, a, b, free=FREE["rigid"])
    x = np.concatenate([a.ravel(), b.ravel()])
    pose = pose_fn(names, 6, None, {"free": FREE["rigid"]})
    pose(x)
    Jr = richardson(pose, x)
    assert np.abs(Jold - Ja).max() < 1e-5 * np.abs(Ja).max()
    assert np.abs(Ja - Jr).max() < 0.1 * max(np.abs(Jold - Jr).max(), 1e-14)


def shots(rng, names, prefix, spread=3000.0):
    return {n: ch.shot(MODEL, rng.uniform(-spread, spread, 3) + [0, 0, 500.0], f"{prefix}/{n}") for n in names}


def assert_same_quantity(q, r, rtol=1e-4):
    """Same value, the same sources with the same widths (in any order, and a source
    whose sensitivities are zero may be left out: the risk reads covariances only), the same
    covariance to the accuracy of the old differences (about 1e-7; 1e-5 for the residuals of a
    3-point fit, where the closed form still meets the extrapolated differences to 2e-9)."""
    assert np.allclose(q.value, r.value, rtol=0, atol=1e-9)
    assert set(q.nonzero_sens()) <= set(r.sens)  # a pose need not list the targets' sources (zero)
    for k in set(q.sens) & set(r.sens):
        assert q.sens[k].shape == r.sens[k].shape, k
    c1, c2 = q.cov(), r.cov()
    # relative to the element's scale, floored at 1e-3 of the largest variance: the residuals
    # of a 3-point fit are nearly degenerate, and the differences' noise shows there first
    d = np.sqrt(np.outer(np.diag(c2), np.diag(c2))) + 1e-3 * np.diag(c2).max() + 1e-300
    assert (np.abs(c1 - c2) / d).max() < rtol


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(3, 7), st.integers(0, 4), st.booleans(), st.booleans())
def test_fitted_points_match_finite_differences(seed, n, m, with_level, excl):
    rng = np.random.default_rng(seed)
    fit_names = [f"F{i}" for i in range(n)]
    meas = shots(rng, fit_names + [f"T{j}" for j in range(m)], "st")
    R = rotation_about(rng.normal(size=3), rng.uniform(0, 3)) if not with_level else \
        _matrix_xyz(0, 0, rng.uniform(-3, 3))
    t = rng.uniform(-5000, 5000, 3)
    vals = np.array([meas[f].value for f in fit_names]) @ R.T + t + rng.normal(size=(n, 3)) * 0.03
    cov = np.diag(rng.uniform(1e-4, 4e-4, 3 * n))
    nominal = ch.field_points(dict(zip(fit_names, vals)), fit_names, cov, "field")
    up = ch.level(MODEL, [0.0, 0.0, 1.0], "lv") if with_level else None
    kw = {"free": FREE["rigid"]}
    if excl and n > 3:
        kw["exclude"] = ["F0"]
    args = ([meas[f] for f in fit_names], [nominal[f] for f in fit_names], [meas[f"T{j}"] for j in range(m)],
            fit_names)
    pts, pose = ch.fitted_points(*args, up=up, **kw)
    pts_fd, pose_fd = fd.fitted_points_fd(*args, up=up, **kw)
    assert len(pts) == len(pts_fd) == m
    for p, q in zip(pts, pts_fd):
        assert_same_quantity(p, q)
    assert_same_quantity(pose, pose_fd)
    res = ch.fit_residuals(*args[:2], fit_names, up=up, **kw)
    assert_same_quantity(res, fd.fit_residuals_fd(*args[:2], fit_names, up=up, **kw))
    if not with_level:
        d = ch.level(MODEL, rng.normal(size=3) * 1e-3 + [0, 0, 1.0], "lv2")
        assert_same_quantity(ch.fitted_direction(*args[:2], d, fit_names, **kw),
                             fd.fitted_direction_fd(*args[:2], d, fit_names, **kw))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(0, 5))
def test_level_frame_points_match_finite_differences(seed, n):
    rng = np.random.default_rng(seed)
    tilt = rng.normal(size=3) * 1e-3
    up = ch.level(MODEL, np.array([0.0, 0.0, 1.0]) + tilt, "lv")
    sh = shots(rng, ["TB1", "TB2"] + [f"P{i}" for i in range(n)], "st")
    pts = [sh[f"P{i}"] for i in range(n)]
    origin = rng.uniform(-5000, 5000, 3)
    got = ch.level_frame_points(up, sh["TB1"], sh["TB2"], pts, origin)
    ref = fd.level_frame_points_fd(up, sh["TB1"], sh["TB2"], pts, origin)
    for p, q in zip(got, ref):
        assert_same_quantity(p, q)
    # and the Jacobian itself against the extrapolated differences
    x = np.concatenate([up.value, sh["TB1"].value, sh["TB2"].value])
    P = np.array([p.value for p in pts]).reshape(-1, 3)
    _, Jf, _ = frame_points_jacobian(x[:3], x[3:6], x[6:9], P, origin)
    if n:
        Jr = richardson(lambda z: frame_from_level_and_points(z[:3], z[3:6], z[6:9], origin).transform.apply(P), x,
                        h_rel=1e-5)
        assert np.abs(Jf.reshape(3 * n, 9) - Jr).max() < 1e-7 * max(1.0, np.abs(Jr).max())


def random_linear(rng, k, keys):
    """A Linear over some of ``keys`` (some all-zero, some with zero rows)."""
    sens = {}
    for key in keys:
        if rng.random() < 0.7:
            m = rng.normal(size=(k, int(rng.integers(1, 4))))
            m[rng.random(k) < 0.3] = 0.0
            if rng.random() < 0.2:
                m[:] = 0.0
            sens[key] = m
    return ch.Linear(rng.normal(size=k), sens)


def dense_stack(parts):
    keys = []
    for p in parts:
        keys += [k for k in p.sens if k not in keys]
    out = {}
    for k in keys:
        w = next(p.sens[k].shape[1] for p in parts if k in p.sens)
        out[k] = np.vstack([p.sens.get(k, np.zeros((len(p.value), w))) for p in parts])
    return np.concatenate([p.value for p in parts]), out


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 4))
def test_packed_algebra_equals_the_dense_one(seed, n_parts):
    # widths are per source: draw them once so the parts agree, as real sources do
    rng = np.random.default_rng(seed)
    keys = [f"s{i}" for i in range(6)]
    widths = {k: int(rng.integers(1, 4)) for k in keys}
    parts = []
    for _ in range(n_parts):
        q = random_linear(rng, 3, keys)
        parts.append(ch.Linear(q.value, {k: rng.normal(size=(3, widths[k])) * (rng.random() < 0.8)
                                         for k in q.sens}))
    v, sens = dense_stack(parts)
    s = ch.stack(parts)
    assert list(s.sens) == list(sens) and np.allclose(s.value, v)
    for k in sens:
        assert np.allclose(s.sens[k], sens[k])
    back = ch.split(s)
    for p, b in zip(parts, back):
        assert np.allclose(p.cov(), b.cov()) and list(b.sens) == list(sens)
    m = ch.mean(parts)
    assert list(m.sens) == list(sens)
    for k in sens:
        assert np.allclose(m.sens[k], sum(sens[k][3 * i:3 * i + 3] for i in range(n_parts)) / n_parts)
    d = ch.difference(parts[0], parts[-1])
    keys_d = list(parts[0].sens) + [k for k in parts[-1].sens if k not in parts[0].sens]
    assert list(d.sens) == keys_d
    for k in keys_d:
        z = np.zeros((3, widths[k]))
        assert np.allclose(d.sens[k], parts[0].sens.get(k, z) - parts[-1].sens.get(k, z))
    cc = sum(parts[0].sens[k] @ parts[-1].sens[k].T for k in parts[0].sens if k in parts[-1].sens)
    assert np.allclose(ch.cross_cov(parts[0], parts[-1]), cc)
    assert np.allclose(s.sigma(), np.sqrt(np.diag(s.cov())))
    assert np.allclose(ch.Linear.from_json(s.to_json()).cov(), s.cov())


def test_an_excluded_point_keeps_its_source_with_zero_sensitivity():
    # the risk's Monte Carlo draws one normal per column of every source: the sources a
    # quantity carries must not depend on which of its sensitivities happen to be zero
    rng = np.random.default_rng(3)
    names = [f"F{i}" for i in range(5)]
    meas = shots(rng, names + ["T"], "st")
    nominal = {k: ch.exact(q.value + 100.0) for k, q in meas.items()}
    (p,), _ = ch.fitted_points([meas[n] for n in names], [nominal[n] for n in names], [meas["T"]], names,
                               exclude=["F0"])
    assert "st/F0" in p.sens and not np.any(p.sens["st/F0"])
    assert sorted(p.sens) == sorted([f"st/{n}" for n in names] + ["st/T"])


@pytest.mark.parametrize("label", list(FREE))
def test_a_fit_without_redundancy_is_not_a_special_case(label):
    # three points and a full similarity: still a minimum, the closed form still holds
    free = FREE[label]
    a, b, _, _ = geometry(11, 3, free, False)
    names = ["A", "B", "C"]
    res = fit(names, a, b, free=free)
    x = np.concatenate([a.ravel(), b.ravel()])
    pose = pose_fn(names, 3, None, {"free": free})
    pose(x)
    Jr = richardson(pose, x)
    assert np.abs(pose_jacobian(res, a, b) - Jr).max() < 1e-5 * max(1.0, np.abs(Jr).max())


def test_a_round_of_shots_at_once_is_shot_by_shot():
    rng = np.random.default_rng(5)
    rounds = [{f"P{i}": rng.uniform(-5000.0, 5000.0, 3) for i in range(7)} for _ in range(2)]
    got = ch.measured_rounds(MODEL, rounds, list(rounds[0]), "X")
    for k, r in enumerate(rounds, start=1):
        for n, p in r.items():
            one = ch.shot(MODEL, p, f"X/r{k}/{n}")
            assert list(got[k - 1][n].sens) == list(one.sens)
            assert np.array_equal(got[k - 1][n].sens[f"X/r{k}/{n}"], one.sens[f"X/r{k}/{n}"])


def test_the_chain_memo_lives_while_the_values_it_used_do():
    from types import SimpleNamespace

    from fieldcal.procedure.uncertainty import Chain

    ctx = SimpleNamespace(values={"a": {"x": 1}}, steps={"a": {"kind": "measure"}}, chain_memo={})
    Chain(ctx).memo["a"] = "linearised a"
    ctx.values["b"] = {"y": 2}  # a later step: the memo stays
    assert Chain(ctx).memo.get("a") == "linearised a"
    ctx.values["a"] = {"x": 1}  # step a redone (equal values, a new result): the memo is cleared
    assert "a" not in Chain(ctx).memo
