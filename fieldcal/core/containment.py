"""Containment check (domain.md §3, Abbe principle).

The ERS points used to locate a station should enclose the targets measured from it.
For each target: inside the convex hull of the ERS points, or outside by how much (the
Euclidean distance to the hull). For a planar (or 3-point) ERS set the hull is the polygon in
its best-fit plane and the distance outside is measured in that plane.

Exact and numpy-only: a target is inside a 3-D hull iff it lies in one of the tetrahedra of
the points; its distance to the hull is the smallest distance to a triangle of the points
(every hull facet is such a triangle and every triangle lies in the hull).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from fieldcal.errors import GeometryError

PLANAR_RATIO = 1e-3  # third principal spread / first below this: treat the ERS set as planar
MAX_POINTS = 24  # brute force over C(n, 4) tetrahedra stays small up to here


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


def _point_triangle_distance(P: np.ndarray, A, B, C) -> np.ndarray:
    """Distances (K, T) from points P (K, 3) to triangles with vertices A, B, C (T, 3 each).

    Ericson, Real-Time Collision Detection, 5.1.5 (closest point on a triangle), vectorised.
    """
    P = P[:, None, :]
    ab, ac = B - A, C - A
    ap = P - A
    d1, d2 = np.sum(ab * ap, -1), np.sum(ac * ap, -1)
    bp = P - B
    d3, d4 = np.sum(ab * bp, -1), np.sum(ac * bp, -1)
    cp = P - C
    d5, d6 = np.sum(ab * cp, -1), np.sum(ac * cp, -1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
    closest = A + v[..., None] * ab + w[..., None] * ac  # interior of the face
    # vertex and edge regions, in the order of Ericson's tests (later ones take precedence
    # only where the earlier ones do not hold)
    regions = []
    regions.append(((d1 <= 0) & (d2 <= 0), np.broadcast_to(A, closest.shape)))
    regions.append(((d3 >= 0) & (d4 <= d3), np.broadcast_to(B, closest.shape)))
    regions.append(((d6 >= 0) & (d5 <= d6), np.broadcast_to(C, closest.shape)))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    regions.append(((vc <= 0) & (d1 >= 0) & (d3 <= 0), A + t_ab[..., None] * ab))
    regions.append(((vb <= 0) & (d2 >= 0) & (d6 <= 0), A + t_ac[..., None] * ac))
    regions.append(((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), B + t_bc[..., None] * (C - B)))
    done = np.zeros(d1.shape, dtype=bool)
    for mask, pt in regions:
        sel = mask & ~done
        closest = np.where(sel[..., None], pt, closest)
        done |= sel
    return np.linalg.norm(P - closest, axis=-1)


def _inside_simplices(P: np.ndarray, H: np.ndarray, tol: float) -> np.ndarray:
    """(K,) True where points P (K, d) lie in some simplex (d + 1 points) of the points H (M, d):
    tetrahedra in 3-D, triangles in the plane of a planar ERS set."""
    d = H.shape[1]
    inside = np.zeros(len(P), dtype=bool)
    for simplex in combinations(range(len(H)), d + 1):
        V = H[list(simplex)]
        M = (V[1:] - V[0]).T
        if abs(np.linalg.det(M)) < 1e-9 * max(1.0, np.abs(M).max()) ** d:
            continue  # a degenerate simplex
        lam = np.linalg.solve(M, (P - V[0]).T).T  # barycentric coordinates of vertices 1..d
        rel = tol / max(1.0, np.abs(M).max())
        inside |= np.all(lam >= -rel, axis=1) & (lam.sum(axis=1) <= 1 + rel)
    return inside


def check(hull_names, hull_xyz, target_names, target_xyz, tol_mm: float = 1e-6) -> list[Containment]:
    """Containment of each target in the hull of the fit points.

    hull_xyz   : (M, 3) mm, the ERS points used for the fit, in the target frame
    target_xyz : (K, 3) mm, the targets measured from the located station, same frame
    """
    H = np.asarray(hull_xyz, dtype=float).reshape(-1, 3)
    P = np.asarray(target_xyz, dtype=float).reshape(-1, 3)
    if len(H) < 3:
        raise GeometryError(f"containment needs at least 3 fit points, got {', '.join(hull_names) or 'none'}")
    if len(H) > MAX_POINTS:
        raise GeometryError(f"containment is checked for at most {MAX_POINTS} fit points, got {len(H)}")
    c = H.mean(axis=0)
    _, sv, Vt = np.linalg.svd(H - c)
    planar = len(H) < 4 or sv[2] < PLANAR_RATIO * sv[0]
    tris = np.array(list(combinations(range(len(H)), 3)))
    if planar:
        basis, normal = Vt[:2], Vt[2]
        Q = P - c
        off = np.abs(Q @ normal)
        q2 = Q @ basis.T
        H2 = (H - c) @ basis.T
        inside = _inside_simplices(q2, H2, tol_mm)
        H3 = np.hstack([H2, np.zeros((len(H2), 1))])
        d = _point_triangle_distance(np.hstack([q2, np.zeros((len(q2), 1))]), H3[tris[:, 0]], H3[tris[:, 1]],
                                     H3[tris[:, 2]]).min(axis=1)
    else:
        off = np.zeros(len(P))
        inside = _inside_simplices(P, H, tol_mm)
        d = _point_triangle_distance(P, H[tris[:, 0]], H[tris[:, 1]], H[tris[:, 2]]).min(axis=1)
    return [
        Containment(str(n), bool(ins), 0.0 if ins else float(dist), float(o))
        for n, ins, dist, o in zip(target_names, inside, d, off)
    ]
