"""The qhull containment test agrees with enumerating every simplex of the fit points.

The reference below is the C(n, 4) enumeration fieldcal used before (kept here as an
independent oracle): inside iff in some tetrahedron (a triangle for a planar set), distance
the smallest distance to any triangle of the points (docs/performance.md). The oracle adds
the segments between the points, so that repeated or collinear points (degenerate
triangles) have a distance too.
"""

from itertools import combinations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.core import containment
from fieldcal.core.containment import PLANAR_RATIO, _point_triangle_distance, check


def _inside_simplices(P, H, tol):
    d = H.shape[1]
    inside = np.zeros(len(P), dtype=bool)
    for simplex in combinations(range(len(H)), d + 1):
        V = H[list(simplex)]
        M = (V[1:] - V[0]).T
        if abs(np.linalg.det(M)) < 1e-9 * max(1.0, np.abs(M).max()) ** d:
            continue
        lam = np.linalg.solve(M, (P - V[0]).T).T
        rel = tol / max(1.0, np.abs(M).max())
        inside |= np.all(lam >= -rel, axis=1) & (lam.sum(axis=1) <= 1 + rel)
    return inside


def _segments(P, H):
    """(K,) smallest distance to any segment between two of the points H (the edges of
    every triangle: this covers degenerate triangles, where the face formula gives NaN)."""
    pairs = np.array(list(combinations(range(len(H)), 2)))
    A, B = H[pairs[:, 0]], H[pairs[:, 1]]
    ab = B - A
    ap = P[:, None, :] - A
    den = np.sum(ab * ab, -1)
    t = np.clip(np.divide(np.sum(ap * ab, -1), den, out=np.zeros_like(ap[..., 0]), where=den > 0), 0, 1)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1).min(axis=1)


def _triangles(P, H, tris):
    with np.errstate(invalid="ignore", divide="ignore"):
        d = _point_triangle_distance(P, H[tris[:, 0]], H[tris[:, 1]], H[tris[:, 2]])
    return np.fmin(np.nanmin(np.where(np.isnan(d), np.inf, d), axis=1), _segments(P, H))


def enumerated(H, P, tol=1e-6):
    c = H.mean(axis=0)
    _, sv, Vt = np.linalg.svd(H - c)
    planar = len(H) < 4 or sv[2] < PLANAR_RATIO * sv[0]
    tris = np.array(list(combinations(range(len(H)), 3)))
    if planar:
        basis, normal = Vt[:2], Vt[2]
        Q = P - c
        off = np.abs(Q @ normal)
        q2, H2 = Q @ basis.T, (H - c) @ basis.T
        inside = _inside_simplices(q2, H2, tol)
        H3 = np.hstack([H2, np.zeros((len(H2), 1))])
        d = _triangles(np.hstack([q2, np.zeros((len(q2), 1))]), H3, tris)
    else:
        off = np.zeros(len(P))
        inside = _inside_simplices(P, H, tol)
        d = _triangles(P, H, tris)
    return inside, np.where(inside, 0.0, d), off


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


@st.composite
def hulls(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(3, 12))
    kind = draw(st.sampled_from(["3d", "planar", "grid", "collinear"]))
    rng = np.random.default_rng(seed)
    if kind == "3d":
        H = rng.uniform(-1000, 1000, (n, 3))
    elif kind == "grid":  # integer lattice: coplanar faces, duplicates, points on facets
        H = rng.integers(-2, 3, (n, 3)).astype(float) * 500.0
    else:
        H2 = rng.uniform(-1000, 1000, (n, 2))
        if kind == "collinear":
            H2[:, 1] = 0.0
        H = np.hstack([H2, np.zeros((n, 1))]) @ _random_rotation(rng).T + rng.uniform(-5000, 5000, 3)
    far = rng.uniform(-3000, 3000, (6, 3)) + H.mean(axis=0)
    # targets on the hull too: vertices, midpoints of pairs, centroids of triples
    i, j, k = rng.integers(0, n, (3, 4))
    on = np.vstack([H[i], (H[i] + H[j]) / 2, (H[i] + H[j] + H[k]) / 3])
    return H, np.vstack([far, on])


@pytest.fixture(params=["numpy", "qhull"])
def facet_finder(request, monkeypatch):
    # up to SMALL_HULL points the facets are found in numpy; force qhull to test it on the same sets
    if request.param == "qhull":
        monkeypatch.setattr(containment, "SMALL_HULL", 0)
    return request.param


@given(case=hulls())
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_hull_test_agrees_with_the_enumeration(facet_finder, case):
    H, P = case
    scale = max(1.0, float(np.abs(H).max()))
    ref_inside, ref_d, ref_off = enumerated(H, P)
    got = check([f"E{i}" for i in range(len(H))], H, [f"p{i}" for i in range(len(P))], P)
    for c, ins, d, off in zip(got, ref_inside, ref_d, ref_off):
        assert c.off_plane_mm == pytest.approx(off, abs=1e-9 * scale)
        if c.inside != ins:
            # only within the numerical fuzz of the boundary (both tolerate 1e-6 mm, shaped differently)
            assert max(c.outside_mm, d) <= 1e-5
        else:
            assert c.outside_mm == pytest.approx(d, abs=1e-9 * scale, rel=1e-9)


def test_many_fit_points_beyond_the_old_limit():
    # 2,000 points on a sphere of radius 1000 mm: the centre is inside, a point at 1500 mm is
    # outside by 500 mm plus the gap between the polyhedron and the sphere there (a few mm)
    rng = np.random.default_rng(7)
    v = rng.normal(size=(2000, 3))
    H = 1000.0 * v / np.linalg.norm(v, axis=1, keepdims=True)
    res = check([f"E{i}" for i in range(len(H))], H, ["c", "out"], [[0, 0, 0], [1500, 0, 0]])
    assert res[0].inside and res[0].outside_mm == 0.0
    assert not res[1].inside and 500.0 <= res[1].outside_mm <= 510.0
