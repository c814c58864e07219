import numpy as np
import pytest

from fieldcal.core.containment import check
from fieldcal.errors import GeometryError

CUBE = np.array([[x, y, z] for x in (0, 1000) for y in (0, 1000) for z in (0, 1000)], float)


def test_inside_and_outside_distances_in_3d():
    res = check([f"E{i}" for i in range(8)], CUBE, ["in", "face", "edge"], [[500, 500, 500], [1200, 500, 500], [1300, 1400, 500]])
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
