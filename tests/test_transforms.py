import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal.core.transforms import Transform, check_rotation, rotation_aligning
from fieldcal.errors import GeometryError, InputError


def random_transform(rng, scale=1.0):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    return Transform(R, rng.uniform(-50000, 50000, 3), scale)


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=50, deadline=None)
def test_inverse_and_compose_are_exact(seed):
    rng = np.random.default_rng(seed)
    A = random_transform(rng, scale=rng.uniform(0.5, 2))
    B = random_transform(rng)
    p = rng.uniform(-50000, 50000, (20, 3))
    assert np.allclose(A.inverse().apply(A.apply(p)), p, atol=1e-8)
    assert np.allclose((A @ B).apply(p), A.apply(B.apply(p)), atol=1e-8)
    ident = (A @ A.inverse()).matrix4()
    assert np.allclose(ident[:3, :3], np.eye(3), atol=1e-14)
    assert np.allclose(ident[:3, 3], 0.0, atol=1e-9)  # mm at 50 m: a few ulp of 5e4


def test_matrix4_round_trip_and_scale():
    rng = np.random.default_rng(1)
    T = random_transform(rng, scale=1.000123)
    T2 = Transform.from_matrix4(T.matrix4())
    assert np.allclose(T2.R, T.R, atol=1e-14)
    assert np.allclose(T2.t, T.t)
    assert T2.scale == pytest.approx(1.000123, rel=1e-13)


def test_from_matrix4_rejects_bad_last_row_and_reflection():
    M = np.eye(4)
    M[3, 0] = 1
    with pytest.raises(InputError):
        Transform.from_matrix4(M)
    M = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(GeometryError):
        Transform.from_matrix4(M)


def test_euler_named_sequence_round_trip():
    angles = np.radians([37.0, 2.0, -1.5])
    T = Transform.from_euler("ZXY", angles, (1, 2, 3))
    seq, back = T.euler("ZXY")
    assert seq == "ZXY"
    assert np.allclose(back, angles, atol=1e-14)
    # intrinsic ZXY = Rz(a) @ Rx(b) @ Ry(c)
    a, b, c = angles
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    Ry = np.array([[np.cos(c), 0, np.sin(c)], [0, 1, 0], [-np.sin(c), 0, np.cos(c)]])
    assert np.allclose(T.R, Rz @ Rx @ Ry, atol=1e-15)


def test_check_rotation_rejects_reflection_and_skew():
    with pytest.raises(GeometryError, match="reflection"):
        check_rotation(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(GeometryError, match="orthonormal"):
        check_rotation(np.eye(3) * 1.01)


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=30, deadline=None)
def test_rotation_aligning(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(2, 3))
    R = rotation_aligning(a, b)
    assert np.allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.allclose(rotation_aligning(a, -a) @ a, -a, atol=1e-9)
