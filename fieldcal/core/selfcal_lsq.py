"""Weighted least squares of a self-calibration network (docs/methods.md §8).

Unknowns: all station coordinates; observations: station-to-station distances with their
sigmas; datum 3-2-1 (x1 y1 z1, y2 z2, z3 fixed at zero). Gauss-Newton from the closed-form
start, a vectorised batch solver for Monte Carlo, and the inner-constraint (free-network)
S-transformation.
"""

from __future__ import annotations

import numpy as np

from fieldcal.errors import GeometryError

DATUM_FIXED = (0, 1, 2, 4, 5, 8)  # x1 y1 z1, y2 z2, z3


def design_matrix(x: np.ndarray, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Computed distances (m,) and their Jacobian (m, 3n) w.r.t. all coordinates (n, 3)."""
    diff = x[i] - x[j]
    dist = np.linalg.norm(diff, axis=1)
    u = diff / dist[:, None]
    a = np.zeros((len(i), x.size))
    rows = np.arange(len(i))
    for ax in range(3):
        a[rows, 3 * i + ax] = u[:, ax]
        a[rows, 3 * j + ax] = -u[:, ax]
    return dist, a


def free_index(n: int) -> np.ndarray:
    """Flat indices of the 3n - 6 coordinates left free by the 3-2-1 datum."""
    return np.setdiff1d(np.arange(3 * n), DATUM_FIXED)


def _rigidity_error(normal: np.ndarray, names, free: np.ndarray) -> GeometryError:
    w, v = np.linalg.eigh(normal)
    vec = np.abs(v[:, 0])
    per_station: dict[str, float] = {}
    for k, idx in enumerate(free):
        nm = names[idx // 3]
        per_station[nm] = max(per_station.get(nm, 0.0), vec[k])
    worst = [nm for nm, s in sorted(per_station.items(), key=lambda t: -t[1]) if s > 0.2]
    return GeometryError(
        "the network is not rigid: the distances do not fix station(s) " + ", ".join(worst[:4]),
        hint="stations coplanar, or too few distances to them; measure more pairs")


def gauss_newton(x0: np.ndarray, obs, *, max_iter: int = 50):
    """Weighted LSQ of all station coordinates in the 3-2-1 datum, from the start x0 (n, 3).

    Returns (x (n, 3), normal matrix of the free coordinates, iterations).
    """
    free = free_index(obs.n_stations)
    w = 1.0 / obs.sigma**2
    x = np.array(x0, dtype=float)
    scale = max(float(np.max(obs.d)), 1.0)
    dist, a = design_matrix(x, obs.i, obs.j)
    cost = float(np.sum(w * (obs.d - dist) ** 2))
    for it in range(1, max_iter + 1):  # noqa: B007 - the iteration count is reported after the loop
        af = a[:, free]
        normal = af.T @ (w[:, None] * af)
        ev = np.linalg.eigvalsh(normal)
        if ev[0] <= 1e-12 * ev[-1]:
            raise _rigidity_error(normal, obs.names, free)
        step = np.linalg.solve(normal, af.T @ (w * (obs.d - dist)))
        lam = 1.0
        while True:
            xn = x.copy()
            xn.flat[free] += lam * step
            dn, an = design_matrix(xn, obs.i, obs.j)
            cn = float(np.sum(w * (obs.d - dn) ** 2))
            if cn <= cost * (1 + 1e-12) + 1e-300 or lam < 1e-6:
                break
            lam *= 0.5
        x, dist, a, cost = xn, dn, an, cn
        if np.max(np.abs(lam * step)) < 1e-13 * scale:
            break
    af = a[:, free]
    return x, af.T @ (w[:, None] * af), it


def inner_constraint_basis(x: np.ndarray) -> np.ndarray:
    """(3n, 6) orthonormal basis of the rigid motions (3 translations, 3 rotations) at x."""
    c = x - x.mean(axis=0)
    n = len(x)
    g = np.zeros((3 * n, 6))
    for k in range(n):
        g[3 * k:3 * k + 3, :3] = np.eye(3)
        px, py, pz = c[k]
        g[3 * k:3 * k + 3, 3:] = [[0, pz, -py], [-pz, 0, px], [py, -px, 0]]
    q, _ = np.linalg.qr(g)
    return q


def to_inner_constraint(cov: np.ndarray, x: np.ndarray) -> np.ndarray:
    """S-transform a covariance (3n, 3n) of any datum to the inner-constraint datum at x."""
    q = inner_constraint_basis(x)
    p = np.eye(len(cov)) - q @ q.T
    return p @ cov @ p.T


def batch_least_squares(x: np.ndarray, obs, d: np.ndarray,
                        iterations: int = 3) -> np.ndarray:
    """Re-solve the network for many distance sets at once (vectorised Gauss-Newton).

    x : (n, 3) mm, the solution to linearise around (start of every sample)
    d : (N, m) mm, simulated distance sets in observation order
    Returns (N, 3n) mm coordinates in the 3-2-1 datum (fixed coordinates are zero).
    """
    n = obs.n_stations
    free = free_index(n)
    w = 1.0 / obs.sigma**2
    xs = np.broadcast_to(x.reshape(-1), (len(d), 3 * n)).copy()
    rows = np.arange(len(obs.i))
    for _ in range(iterations):
        pts = xs.reshape(len(d), n, 3)
        diff = pts[:, obs.i] - pts[:, obs.j]
        dist = np.linalg.norm(diff, axis=2)
        u = diff / dist[..., None]
        a = np.zeros((len(d), len(rows), 3 * n))
        for ax in range(3):
            a[:, rows, 3 * obs.i + ax] = u[..., ax]
            a[:, rows, 3 * obs.j + ax] -= u[..., ax]
        af = a[:, :, free]
        normal = np.einsum("kmp,m,kmq->kpq", af, w, af, optimize=True)
        rhs = np.einsum("kmp,m,km->kp", af, w, d - dist, optimize=True)
        xs[:, free] += np.linalg.solve(normal, rhs[..., None])[..., 0]
    return xs
