import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal.core.frames import frame_from_level_and_points, up_from_tilts
from fieldcal.core.transforms import Transform
from fieldcal.errors import GeometryError


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=40, deadline=None)
def test_frame_recovers_assembly_frame(seed):
    # Truth: assembly frame with z up, TB1/TB2 along +x (horizontal), M assigned.
    rng = np.random.default_rng(seed)
    m = np.array([3000.0, 0.0, 5000.0])
    tb1_a = m + [-2500.0, 0.0, rng.uniform(-50, 50)]
    tb2_a = 2 * m - tb1_a  # M is the midpoint
    tb2_a[2] = 2 * m[2] - tb1_a[2]
    t_mm = rng.uniform(-9000, 9000, 3)
    T_station_from_assembly = Transform.from_euler("ZXY", [rng.uniform(-3, 3), 0.003, -0.002], t_mm)
    up_station = T_station_from_assembly.apply_vectors([0, 0, 1.0])
    tb1 = T_station_from_assembly.apply(tb1_a)
    tb2 = T_station_from_assembly.apply(tb2_a)
    fr = frame_from_level_and_points(up_station, tb1, tb2, m)
    T = fr.transform  # assembly from station
    p = rng.uniform(-5000, 5000, (5, 3))
    assert np.allclose(T.apply(T_station_from_assembly.apply(p)), p, atol=1e-8)
    assert np.allclose(T.apply((tb1 + tb2) / 2), m, atol=1e-9)
    assert fr.baseline_mm == pytest.approx(5000.0, rel=1e-9)


def test_frame_rows_follow_domain_definition():
    up = np.array([0.0, 0.0, 1.0])
    fr = frame_from_level_and_points(up, [0, 0, 0], [0, 100, 10], (0, 0, 0))
    # x = horizontal projection of TB2 - TB1 = +y of the station; z = up; y = z x x = -x
    assert fr.transform.R == pytest.approx(np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]], float))
    assert fr.transform.apply([0, 50, 5]) == pytest.approx([0, 0, 0])


@pytest.mark.parametrize(
    "up,tb1,tb2,match",
    [
        (None, [0, 0, 0], [1000, 0, 0], "no level"),
        ([0, 0, 0], [0, 0, 0], [1000, 0, 0], "zero"),
        ([0, 0, 1], [5, 5, 5], [5, 5, 5], "coincide"),
        ([0, 0, 1], [0, 0, 0], [1e-4, 0, 2000], "vertical"),
        ([0, 0, 1], [0, 0, np.nan], [1000, 0, 0], "finite"),
    ],
)
def test_degenerate_frames_are_errors(up, tb1, tb2, match):
    with pytest.raises(GeometryError, match=match):
        frame_from_level_and_points(up, tb1, tb2)


def test_up_from_tilts():
    assert up_from_tilts(0.0, 0.0) == pytest.approx([0, 0, 1])
    u = up_from_tilts(1e-3, 0.0)
    assert np.linalg.norm(u) == pytest.approx(1.0)
    assert u[1] == pytest.approx(np.sin(1e-3), rel=1e-9)
    with pytest.raises(GeometryError):
        up_from_tilts(1.0, 0.0)
