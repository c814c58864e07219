"""Containment check (domain.md §3, Abbe principle).

The ERS points used to locate a station should enclose the targets measured from it.
For each target: inside the convex hull of the ERS points, or outside by how much. For a
planar (or 3-point) ERS set the hull is taken in its best-fit plane and the distance outside
is measured in that plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.errors import GeometryError

PLANAR_RATIO = 1e-3  # third principal spread / first below this: treat the ERS set as planar


@dataclass(frozen=True)
class Containment:
    """One target's relation to the hull of the fit points.

    point        : target name
    inside       : True when inside (or on) the hull
    outside_mm   : distance outside the hull, 0 when inside (in-plane for a planar hull)
    off_plane_mm : distance from the plane of a planar ERS set, else 0
    """

    point: str
    inside: bool
    outside_mm: float
    off_plane_mm: float = 0.0


def _distance_to_hull(p: np.ndarray, vertices: np.ndarray) -> float:
    """Euclidean distance from p to the convex hull of vertices (0 when inside)."""
    from scipy.optimize import nnls

    # min ||V^T lam - p|| with lam >= 0, sum lam = 1 (the sum enforced by a heavy row)
    scale = max(1.0, float(np.abs(vertices - p).max()))
    heavy = 1e4 * scale
    A = np.vstack([vertices.T, heavy * np.ones(len(vertices))])
    b = np.concatenate([p, [heavy]])
    lam, _ = nnls(A, b)
    lam = lam / lam.sum()
    return float(np.linalg.norm(vertices.T @ lam - p))


def check(hull_names, hull_xyz, target_names, target_xyz, tol_mm: float = 1e-6) -> list[Containment]:
    """Containment of each target in the hull of the fit points.

    hull_xyz   : (M, 3) mm, the ERS points used for the fit, in the target frame
    target_xyz : (K, 3) mm, the targets measured from the located station, same frame
    """
    H = np.asarray(hull_xyz, dtype=float).reshape(-1, 3)
    P = np.asarray(target_xyz, dtype=float).reshape(-1, 3)
    if len(H) < 3:
        raise GeometryError(f"containment needs at least 3 fit points, got {', '.join(hull_names) or 'none'}")
    c = H.mean(axis=0)
    _, sv, Vt = np.linalg.svd(H - c)
    planar = len(H) < 4 or sv[2] < PLANAR_RATIO * sv[0]
    out = []
    if planar:
        basis = Vt[:2]
        normal = Vt[2]
        H2 = (H - c) @ basis.T
        for name, p in zip(target_names, P):
            q = p - c
            off = float(abs(q @ normal))
            d = _distance_to_hull(np.append(q @ basis.T, 0.0), np.hstack([H2, np.zeros((len(H2), 1))]))
            out.append(Containment(str(name), d <= tol_mm, 0.0 if d <= tol_mm else d, off))
    else:
        for name, p in zip(target_names, P):
            d = _distance_to_hull(p, H)
            out.append(Containment(str(name), d <= tol_mm, 0.0 if d <= tol_mm else d))
    return out
