import numpy as np
import pytest

from fieldcal.core.containment import check
from fieldcal.errors import GeometryError

CUBE = np.array([[x, y, z] for x in (0, 1000) for y in (0, 1000) for z in (0, 1000)], float)


def test_inside_and_outside_distances_in_3d():
    targets = [[500, 500, 500], [1200, 500, 500], [1300, 1400, 500]]
    res = check([f"E{i}" for i in range(8)], CUBE, ["in", "face", "edge"], targets)
    got = {c.point: c for c in res}
    assert got["in"].inside and got["in"].outside_mm == 0.0
    assert not got["face"].inside and got["face"].outside_mm == pytest.approx(200.0, abs=1e-3)
    assert got["edge"].outside_mm == pytest.approx(500.0, abs=1e-3)  # hypot(300, 400)


def test_planar_set_measured_in_plane():
    square = np.array([[0, 0, 0], [1000, 0, 0], [1000, 1000, 0], [0, 1000, 0]], float)
    res = check(list("ABCD"), square, ["above", "beside"], [[500, 500, 300], [1100, 500, 0]])
    above, beside = res
    assert above.inside and above.off_plane_mm == pytest.approx(300.0)
    assert not beside.inside and beside.outside_mm == pytest.approx(100.0, abs=1e-3)


def test_needs_three_points():
    with pytest.raises(GeometryError):
        check(["A", "B"], CUBE[:2], ["p"], [[0, 0, 0]])


def test_distance_matches_a_brute_force_projection():
    # random hull, random exterior points: compare with a dense sampling of the hull surface
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @given(st.integers(0, 2**32 - 1))
    @settings(max_examples=25, deadline=None)
    def run(seed):
        rng = np.random.default_rng(seed)
        H = rng.uniform(-1000, 1000, (6, 3))
        P = rng.uniform(-3000, 3000, (5, 3))
        res = check([f"E{i}" for i in range(6)], H, [f"p{i}" for i in range(5)], P)
        # reference: nnls on convex combinations (the exact distance to the hull)
        from scipy.optimize import nnls

        for c, p in zip(res, P):
            A = np.vstack([H.T, 1e7 * np.ones(6)])
            lam, _ = nnls(A, np.concatenate([p, [1e7]]))
            lam /= lam.sum()
            ref = np.linalg.norm(H.T @ lam - p)
            assert c.outside_mm == pytest.approx(ref if ref > 1e-6 else 0.0, abs=1e-3)
            assert c.inside == (ref <= 1e-3) or abs(ref) < 1e-2

    run()
