"""Containment check (docs/methods.md §3, Abbe principle).

The ERS points used to locate a station should enclose the targets measured from it.
For each target: inside the convex hull of the ERS points, or outside by how much (the
Euclidean distance to the hull). For a planar (or 3-point) ERS set the hull is the polygon in
its best-fit plane and the distance outside is measured in that plane.

The hull comes from qhull (scipy.spatial.ConvexHull, O(n log n); a few points are done in
numpy, which spares the scipy.spatial import): a target is inside when
it is within ``tol_mm`` of the inner side of every facet plane; the distance of an outside
target is the smallest distance to a hull facet (triangles in 3-D, edges in the plane). This
gives the same answers as testing every tetrahedron and triangle of the points, without the
C(n, 4) cost (docs/performance.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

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


def _point_triangle_distance(P: np.ndarray, A, B, C) -> np.ndarray:
    """Distances (K, T) from points P (K, 3) to triangles with vertices A, B, C (T, 3 each)."""
    return _triangle_distance(P[:, None, :], A, B, C)


def _triangle_distance(P: np.ndarray, A, B, C) -> np.ndarray:
    """Distance from P to the triangle A, B, C, element-wise over broadcast (..., 3) arrays.

    Ericson, Real-Time Collision Detection, 5.1.5 (closest point on a triangle), vectorised.
    """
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


def _segment_distance(P: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Distance from P to the segment A -> B element-wise over broadcast (..., d) arrays; A == B
    is a point."""
    ab = B - A
    ap = P - A
    den = np.sum(ab * ab, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(den > 0, np.sum(ap * ab, -1) / den, 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1)


def _visible_facet_distance(P: np.ndarray, H: np.ndarray, facets: np.ndarray, S: np.ndarray) -> np.ndarray:
    """(K,) distance from the outside points P (K, d) to the hull, given their signed distances
    S (K, F) to the facet planes.

    The nearest point of a convex hull to an outside point lies on a facet that the point sees
    (a positive plane distance), so only those (point, facet) pairs are measured: triangles in
    3-D, edges in the plane (docs/performance.md).
    """
    k, f = np.nonzero(S > 0)
    V = H[facets[f]]  # (pairs, d, d): the facet's vertices
    if H.shape[1] == 3:
        d = _triangle_distance(P[k], V[:, 0], V[:, 1], V[:, 2])
    else:
        d = _segment_distance(P[k], V[:, 0], V[:, 1])
    out = np.full(len(P), np.inf)
    np.minimum.at(out, k, d)
    return out


SMALL_HULL = 24  # up to here the facets are found in numpy (no scipy.spatial import, ~0.3 s)


def _facets_small(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hull facets of a few points (M, d), d = 2 or 3, without qhull: every triangle (edge in
    the plane) of the points that has all the points on one side of its plane.

    Returns (simplices (F, d) point indices, equations (F, d + 1): outward unit normal and
    offset, n . x + b <= 0 inside), like scipy.spatial.ConvexHull. Coplanar points on a hull
    face give several overlapping triangles of that face, which changes neither test. No
    facets: the points are collinear (in the plane).
    """

    m, dim = H.shape
    simp = np.array(list(combinations(range(m), dim)))
    V = H[simp]
    if dim == 3:
        nrm = np.cross(V[:, 1] - V[:, 0], V[:, 2] - V[:, 0])
    else:
        e = V[:, 1] - V[:, 0]
        nrm = np.stack([-e[:, 1], e[:, 0]], axis=1)
    length = np.linalg.norm(nrm, axis=1)
    scale = max(1.0, float(np.ptp(H, axis=0).max()))
    ok = length > 1e-12 * scale ** (dim - 1)  # not a degenerate triangle (or a repeated point)
    simp, V, u = simp[ok], V[ok], nrm[ok] / length[ok, None]
    b = -np.sum(u * V[:, 0], axis=1)
    S = H @ u.T + b  # (M, F) signed distances of all points to each candidate plane
    eps = 1e-9 * scale
    below, above = np.all(S <= eps, axis=0), np.all(S >= -eps, axis=0)
    keep = (below | above) & ~(below & above)
    u = np.where(above[:, None], -u, u)  # outward: the points on the negative side
    b = np.where(above, -b, b)
    return simp[keep], np.hstack([u, b[:, None]])[keep]


def _facets(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(simplices, equations) of the hull of H: numpy for a few points, qhull beyond."""
    if len(H) <= SMALL_HULL:
        return _facets_small(H)
    from scipy.spatial import ConvexHull, QhullError  # lazy import: scipy only for larger hulls

    try:
        hull = ConvexHull(H)
    except QhullError:
        if H.shape[1] == 3:
            raise GeometryError("the fit points span no volume and no plane (qhull failed)") from None
        return np.zeros((0, 2), dtype=int), np.zeros((0, 3))
    return hull.simplices, hull.equations


def _hull_test(P: np.ndarray, H: np.ndarray, tol: float, facets=_facets) -> tuple[np.ndarray, np.ndarray]:
    """(inside, distance) of the points P (K, d) against the convex hull of H (M, d), d = 2 or 3.

    The hull's facets with outward unit normals (qhull, scipy.spatial.ConvexHull, for more
    than SMALL_HULL points): a point is inside when it is at most ``tol`` outside every facet
    plane, and the distance of an outside point is the distance to its nearest visible facet
    (docs/performance.md). O(M log M) for the hull, O(K x facets) for the plane tests. A hull
    of no area in the plane (collinear points) is a segment: nothing is inside it, the
    distance is to the segment.
    """
    simplices, eq = facets(H)
    if not len(eq):
        axis = np.linalg.svd(H - H.mean(axis=0), full_matrices=False)[2][0]
        s = H @ axis
        A, B = H[int(np.argmin(s))], H[int(np.argmax(s))]
        return np.zeros(len(P), dtype=bool), _segment_distance(P, A, B)
    inside = np.zeros(len(P), dtype=bool)
    d = np.zeros(len(P))
    step = max(1, 2_000_000 // max(1, len(eq)))  # K x facets in chunks of a few million numbers
    for a in range(0, len(P), step):
        S = P[a:a + step] @ eq[:, :-1].T + eq[:, -1]
        ins = S.max(axis=1) <= tol
        inside[a:a + step] = ins
        if not ins.all():
            d[a:a + step][~ins] = _visible_facet_distance(P[a:a + step][~ins], H, simplices, S[~ins])
    return inside, d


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
    _, sv, Vt = np.linalg.svd(H - c, full_matrices=False)
    planar = len(H) < 4 or sv[2] < PLANAR_RATIO * sv[0]
    if planar:
        basis, normal = Vt[:2], Vt[2]
        Q = P - c
        off = np.abs(Q @ normal)
        inside, d = _hull_test(Q @ basis.T, (H - c) @ basis.T, tol_mm)
    else:
        off = np.zeros(len(P))
        inside, d = _hull_test(P, H, tol_mm)
    return [
        Containment(str(n), bool(ins), 0.0 if ins else float(dist), float(o))
        for n, ins, dist, o in zip(target_names, inside, d, off)
    ]
