import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal.core.bestfit import fit, rotation_fit
from fieldcal.core.tolerance import Tolerance
from fieldcal.core.transforms import Transform
from fieldcal.errors import GeometryError, InputError
from tests.test_transforms import random_transform

seeds = st.integers(0, 2**32 - 1)


def names(n):
    return [f"ERS{i + 1}" for i in range(n)]


def angle_between(R1, R2):
    return Transform(R1 @ R2.T, np.zeros(3)).rotation_angle()


@given(seeds, st.integers(3, 12))
@settings(max_examples=60, deadline=None)
def test_rigid_motion_at_50m_recovered(seed, n):
    # a random rigid motion at 50 m scale is recovered to 1e-9 mm and 1e-12 rad
    rng = np.random.default_rng(seed)
    T = random_transform(rng)
    a = rng.uniform(-25000, 25000, (n, 3))
    b = T.apply(a)
    r = fit(names(n), a, b)
    assert angle_between(r.transform.R, T.R) < 1e-12
    assert np.abs(r.transform.apply(a) - b).max() < 1e-9
    assert r.rms < 1e-9 and r.outcome == "pass"
    assert r.dof == 3 * n - 6


@given(seeds)
@settings(max_examples=30, deadline=None)
def test_invariant_to_point_order(seed):
    rng = np.random.default_rng(seed)
    T = random_transform(rng)
    a = rng.uniform(-5000, 5000, (8, 3))
    b = T.apply(a) + rng.normal(scale=0.02, size=(8, 3))
    perm = rng.permutation(8)
    r1 = fit(names(8), a, b)
    r2 = fit([names(8)[i] for i in perm], a[perm], b[perm])
    assert np.allclose(r1.transform.R, r2.transform.R, atol=1e-13)
    assert np.allclose(r1.transform.t, r2.transform.t, atol=1e-9)
    assert r1.rms == pytest.approx(r2.rms, rel=1e-9)


@given(seeds)
@settings(max_examples=30, deadline=None)
def test_integer_weights_equal_repeated_points(seed):
    rng = np.random.default_rng(seed)
    T = random_transform(rng)
    a = rng.uniform(-5000, 5000, (5, 3))
    b = T.apply(a) + rng.normal(scale=0.05, size=(5, 3))
    w = np.array([1, 2, 3, 1, 2])
    rw = fit(names(5), a, b, weights=w)
    idx = np.repeat(np.arange(5), w)
    rr = fit([f"p{i}" for i in range(len(idx))], a[idx], b[idx])
    assert np.allclose(rw.transform.R, rr.transform.R, atol=1e-12)
    assert np.allclose(rw.transform.t, rr.transform.t, atol=1e-8)


def test_zero_weight_and_excluded_points_get_residuals():
    rng = np.random.default_rng(3)
    T = random_transform(rng)
    a = rng.uniform(-5000, 5000, (6, 3))
    b = T.apply(a)
    b[5] += [1.0, 0, 0]  # a blunder
    r = fit(names(6), a, b, exclude=["ERS6"])
    assert r.rms < 1e-9
    assert r.n_points == 5 and not r.used[5]
    assert r.residuals[5] == pytest.approx([-1.0, 0, 0], abs=1e-9)  # e = T(a) - b
    table = {row["point"]: row for row in r.residual_table()}
    assert table["ERS6"]["used"] is False and table["ERS6"]["d"] == pytest.approx(1.0)


@given(seeds, st.sets(st.sampled_from(["tx", "ty", "tz", "rx", "ry", "rz"]), min_size=1, max_size=5))
@settings(max_examples=40, deadline=None)
def test_locked_dof_keep_their_values(seed, locked):
    rng = np.random.default_rng(seed)
    T = Transform.from_euler("xyz", rng.uniform(-0.3, 0.3, 3), rng.uniform(-1000, 1000, 3))
    a = rng.uniform(-5000, 5000, (6, 3))
    b = T.apply(a) + rng.normal(scale=0.01, size=(6, 3))
    initial = Transform.from_euler("xyz", [0.01, -0.02, 0.03], [5.0, -6.0, 7.0])
    free = [d for d in ("tx", "ty", "tz", "rx", "ry", "rz") if d not in locked]
    r = fit(names(6), a, b, free=free, initial=initial)
    init_t = dict(zip(("tx", "ty", "tz"), initial.t))
    for d in locked & {"tx", "ty", "tz"}:
        assert r.transform.t["xyz".index(d[1])] == pytest.approx(init_t[d], abs=1e-12)
    # rotations parametrised as R = Rz(rz) Ry(ry) Rx(rx): extrinsic xyz
    _, ang = r.transform.euler("xyz")
    _, ang0 = initial.euler("xyz")
    for d in locked & {"rx", "ry", "rz"}:
        k = "xyz".index(d[1])
        assert ang[k] == pytest.approx(ang0[k], abs=1e-12)
    assert r.dof == 18 - len(free)
    # nothing beats the free fit: the locked fit can only be worse or equal
    assert r.rms >= fit(names(6), a, b).rms - 1e-12


@given(seeds)
@settings(max_examples=40, deadline=None)
def test_four_dof_fit_never_tilts(seed):
    rng = np.random.default_rng(seed)
    up = np.array([0, 0, 1.0]) + rng.normal(scale=2e-3, size=3)
    up /= np.linalg.norm(up)
    a = rng.uniform(-5000, 5000, (5, 3))
    b = rng.uniform(-5000, 5000, (5, 3))  # unrelated: the fit must still keep up = z
    r = fit(names(5), a, b, up=up)
    assert np.allclose(r.transform.apply_vectors(up), [0, 0, 1], atol=1e-14)
    assert r.free == ("tx", "ty", "tz", "rz") and r.dof == 15 - 4


def test_four_dof_recovers_levelled_station():
    rng = np.random.default_rng(11)
    T = Transform.from_euler("ZXY", [0.7, 0.001, -0.002], [100.0, 200.0, 300.0])
    up_station = T.inverse().apply_vectors([0, 0, 1.0])
    a = rng.uniform(-5000, 5000, (4, 3))
    r = fit(names(4), a, T.apply(a), up=up_station)
    assert angle_between(r.transform.R, T.R) < 1e-13
    assert np.allclose(r.transform.t, T.t, atol=1e-9)


def test_umeyama_1991_example_and_reflection_trap():
    # Source: S. Umeyama, IEEE TPAMI 13(4):376-380, 1991, sec. IV (../shared/oracles/bestfit.json).
    # 2-D similarity: a fit about the vertical (level up = z) with scale free is the 2-D problem.
    x = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0]], float)
    y = np.array([[0, 0, 0], [-1, 0, 0], [0, 2, 0]], float)
    r = fit(["a", "b", "c"], x, y, up=[0, 0, 1], free=["tx", "ty", "tz", "rz", "s"])
    R2 = r.transform.R[:2, :2]
    assert R2 == pytest.approx(np.array([[0.8320502943378437, 0.5547001962252291],
                                        [-0.5547001962252291, 0.8320502943378437]]), abs=1e-12)
    assert r.transform.scale == pytest.approx(0.7211102550927978, abs=1e-12)
    assert r.transform.t[:2] == pytest.approx([-0.8, 0.4], abs=1e-12)
    assert np.sum(r.norms**2) / 3 == pytest.approx(0.5333333333333334, rel=1e-9)  # mean squared error
    assert np.linalg.det(r.transform.R) == pytest.approx(1.0)


def test_3d_mirror_image_is_not_fitted_by_a_reflection():
    rng = np.random.default_rng(5)
    a = rng.uniform(-1000, 1000, (6, 3))
    b = a * [1, 1, -1]  # a mirror image: only a reflection fits exactly
    r = fit(names(6), a, b)
    assert np.linalg.det(r.transform.R) == pytest.approx(1.0)
    assert r.rms > 1.0


def test_scipy_align_vectors_rssd_case():
    # Source: scipy 1.17.1 test_rotation.py::test_align_vectors_rssd_sensitivity
    a = np.array([[0, 1, 0], [0, 1, 1], [0, 1, 1]], float)
    b = np.array([[1, 0, 0], [1, 1.1, 0], [1, 0.9, 0]], float)
    R, rssd = rotation_fit(b, a)  # R b ~ a
    assert rssd == pytest.approx(0.141421356237308, abs=1e-6)
    assert R == pytest.approx(np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float), abs=1e-6)
    # the same through fit() with the translation locked at zero
    r = fit(["p", "q", "r"], b, a, free=["rx", "ry", "rz"])
    assert r.transform.R == pytest.approx(R, abs=1e-12)
    assert np.sqrt(np.sum(r.norms**2)) == pytest.approx(0.141421356237308, abs=1e-6)


def test_scipy_improper_rotation_issue_10444():
    # Source: scipy test_align_vectors_improper_rotation (scipy issue 10444): an exact proper rotation
    a = np.array([[0.89299824, -0.44372674, 0.0752378], [0.60221789, -0.47564102, -0.6411702]])
    b = np.array([[0.02386536, -0.82176463, 0.5693271], [-0.27654929, -0.95191427, -0.1318321]])
    R, rssd = rotation_fit(b, a)
    assert rssd == pytest.approx(0.0, abs=1e-6)
    assert b @ R.T == pytest.approx(a, abs=1e-6)
    assert np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "a,b,rssd",
    [
        # Source: scipy test_align_vectors_align_constrain, weights [inf, 1] (here 1e12, 1)
        ([[0, 1, 0], [0, 1, 1]], [[1, 0, 0], [1, 1, 0]], 0.0),
        ([[0, 1, 0], [0, 1, 1]], [[1, 0, 0], [1, 2, 0]], 1.0),
        ([[-1, 3, 2], [1, -1, 2]], [[1, 2, 3], [-2, 3, -1]], 1.3101595297515016),
    ],
)
def test_scipy_primary_constraint(a, b, rssd):
    a, b = np.array(a, float), np.array(b, float)
    R, _ = rotation_fit(b, a, weights=[1e12, 1.0])
    secondary = np.linalg.norm(a[1] - R @ b[1])
    assert secondary == pytest.approx(rssd, abs=1e-5)


@pytest.mark.parametrize("n", [0, 1, 2])
def test_too_few_points(n):
    with pytest.raises(GeometryError, match="at least 3"):
        fit(names(n), np.zeros((n, 3)), np.zeros((n, 3)))


def test_collinear_points_named():
    a = np.array([[0, 0, 0], [1000, 0, 0], [2000, 0, 1e-6]], float)
    with pytest.raises(GeometryError, match="ERS1, ERS2, ERS3 are \\(nearly\\) collinear"):
        fit(names(3), a, a)


def test_nan_duplicate_and_unknown_dof():
    a = np.eye(3) * 1000
    bad = a.copy()
    bad[1, 2] = np.nan
    with pytest.raises(InputError, match="ERS2"):
        fit(names(3), bad, a)
    with pytest.raises(InputError, match="duplicate point names: A"):
        fit(["A", "A", "B"], a, a)
    with pytest.raises(InputError, match="unknown degrees of freedom: q"):
        fit(names(3), a, a, free=["q"])
    with pytest.raises(InputError, match="not in the fit: X"):
        fit(names(3), a, a, exclude=["X"])


def test_scale_free_fit():
    rng = np.random.default_rng(9)
    T = random_transform(rng, scale=1.0002)
    a = rng.uniform(-5000, 5000, (6, 3))
    r = fit(names(6), a, T.apply(a), free=["tx", "ty", "tz", "rx", "ry", "rz", "s"])
    assert r.transform.scale == pytest.approx(1.0002, rel=1e-13)
    assert r.dof == 18 - 7


def test_outcome_three_states():
    rng = np.random.default_rng(2)
    T = random_transform(rng)
    a = rng.uniform(-5000, 5000, (6, 3))
    b = T.apply(a) + rng.normal(scale=0.03, size=(6, 3))
    r = fit(names(6), a, b)
    assert fit(names(6), a, b, tolerance=Tolerance(rms_mm=10 * r.rms)).outcome == "pass"
    assert fit(names(6), a, b, tolerance=Tolerance(rms_mm=1.1 * r.rms)).outcome == "warn"
    assert fit(names(6), a, b, tolerance=Tolerance(rms_mm=0.9 * r.rms)).outcome == "fail"
    assert fit(names(6), a, b, tolerance=Tolerance(max_mm=0.9 * r.max_abs)).outcome == "fail"
