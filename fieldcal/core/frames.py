"""The assembly frame from a level and two direction points (docs/methods.md §4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.core.transforms import Transform, rotation_about
from fieldcal.errors import GeometryError

DEFAULT_ORIGIN_MM = (3000.0, 0.0, 5000.0)  # the seed experiment's assigned M
MIN_HORIZONTAL_MM = 1.0  # TB1-TB2 must be at least this far apart horizontally


@dataclass(frozen=True)
class LevelFrame:
    """T_assembly_from_station built from up, TB1 and TB2.

    transform    : T_assembly_from_station
    m_station    : (3,) mm, M = (TB1 + TB2) / 2 in the station frame
    m_assembly   : (3,) mm, the value assigned to M
    baseline_mm  : horizontal distance TB1-TB2
    tilt_rad     : angle between the level and the station z axis
    """

    transform: Transform
    m_station: np.ndarray
    m_assembly: np.ndarray
    baseline_mm: float
    tilt_rad: float


def up_from_tilts(tilt_x_rad: float, tilt_y_rad: float) -> np.ndarray:
    """Gravity-up in the station frame from two tilt readings.

    tilt_x_rad : rotation of the station about its x axis relative to level
    tilt_y_rad : rotation of the station about its y axis relative to level
    Up is the station z axis rotated back by these tilts: u = Ry(-ty) Rx(-tx) (0, 0, 1).
    """

    for v in (tilt_x_rad, tilt_y_rad):
        if not np.isfinite(v) or abs(v) > np.radians(10):
            raise GeometryError(f"tilt reading {v!r} rad is not a plausible level (|tilt| <= 10 deg)")
    R = rotation_about([0, 1, 0], -tilt_y_rad) @ rotation_about([1, 0, 0], -tilt_x_rad)
    return R @ np.array([0.0, 0.0, 1.0])


def frame_from_level_and_points(up, tb1, tb2, m_assigned=DEFAULT_ORIGIN_MM) -> LevelFrame:
    """docs/methods.md §4: x along the horizontal projection of TB2 - TB1, z = up, y = z x x.

    up  : (3,) gravity-up in the station frame (any length)
    tb1, tb2 : (3,) mm in the station frame
    m_assigned : (3,) mm, the assembly coordinates given to M = (TB1 + TB2) / 2
    """
    if up is None:
        raise GeometryError("no level reading: the two-points-plus-level frame needs one")
    u = np.asarray(up, dtype=float).reshape(-1)
    tb1 = np.asarray(tb1, dtype=float).reshape(-1)
    tb2 = np.asarray(tb2, dtype=float).reshape(-1)
    m_assigned = np.asarray(m_assigned, dtype=float).reshape(-1)
    for label, v in (("level", u), ("TB1", tb1), ("TB2", tb2), ("origin M", m_assigned)):
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise GeometryError(f"{label} must be three finite numbers")
    nu = np.linalg.norm(u)
    if nu < 1e-12:
        raise GeometryError("the level (up vector) is zero")
    u = u / nu
    d = tb2 - tb1
    if np.linalg.norm(d) < MIN_HORIZONTAL_MM:
        raise GeometryError("TB1 and TB2 coincide: no direction for the x axis")
    h = d - np.dot(d, u) * u
    baseline = float(np.linalg.norm(h))
    if baseline < MIN_HORIZONTAL_MM or baseline < 1e-6 * np.linalg.norm(d):
        raise GeometryError(
            f"TB2 - TB1 is (nearly) vertical: horizontal baseline {baseline:.4f} mm",
            hint="the direction points must be apart horizontally",
        )
    x = h / baseline
    z = u
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    m_station = (tb1 + tb2) / 2.0
    t = m_assigned - R @ m_station
    tilt = float(np.arccos(np.clip(u[2], -1.0, 1.0)))
    return LevelFrame(Transform(R, t), m_station, m_assigned, baseline, tilt)


def frame_points_jacobian(up, tb1, tb2, points,
                          m_assigned=DEFAULT_ORIGIN_MM) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points carried into the level frame and their first-order sensitivities, closed form.

    Returns (p (N, 3) mm in the assembly frame, Jf (N, 3, 9) d p_i / d(up, TB1, TB2), R): with
    q_i = p_i - M_station, p'_i = R q_i + M, so dp'_i = dR q_i + R (dp_i - dM_station) and
    d p'_i / d p_i = R (docs/uncertainty.md). The frame is the one frame_from_level_and_points
    builds (its checks included).
    """
    fr = frame_from_level_and_points(up, tb1, tb2, m_assigned)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    u = np.asarray(up, dtype=float).reshape(3)
    nu = float(np.linalg.norm(u))
    uh = u / nu
    d = np.asarray(tb2, dtype=float).reshape(3) - np.asarray(tb1, dtype=float).reshape(3)
    I3, Z3 = np.eye(3), np.zeros((3, 3))
    Juh = np.hstack([(I3 - np.outer(uh, uh)) / nu, Z3, Z3])
    Jd = np.hstack([Z3, -I3, I3])
    du = float(d @ uh)
    h = d - du * uh
    nh = float(np.linalg.norm(h))
    Jh = (I3 - np.outer(uh, uh)) @ Jd - np.outer(uh, d @ Juh) - du * Juh
    R = fr.transform.R
    x, y, z = R
    Jx = (I3 - np.outer(x, x)) @ Jh / nh
    Jy = np.cross(z, Jx, axisa=0, axisb=0, axisc=0) - np.cross(x, Juh, axisa=0, axisb=0, axisc=0)
    Jrows = np.stack([Jx, Jy, Juh])  # (3 rows of R, 3, 9)
    q = pts - fr.m_station
    Jm = np.hstack([Z3, I3 / 2, I3 / 2])
    Jf = np.einsum("nb,abk->nak", q, Jrows) - (R @ Jm)[None]
    return fr.transform.apply(pts), Jf, R
