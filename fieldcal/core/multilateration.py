"""Target multilateration: a target from its distances to known stations (paper eq. 1).

``|M_i - T|^2 = d_i^2`` for i = 1..n (docs/methods.md §8). n = 3 is solved in closed form, with the
mirror ambiguity about the stations' plane resolved by a stated side; n > 3 by weighted least
squares (Gauss-Newton). The covariance combines the distance noise, ``(A^T W A)^-1``, and the
stations' own (calibration) covariance carried through ``dT/dM``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.errors import GeometryError, InputError

# Relative smallest spread of the stations below which they count as coplanar.
COPLANAR_RATIO = 1e-6


@dataclass(frozen=True)
class TargetFix:
    """One located target.

    position              : (3,) mm
    covariance            : (3, 3) mm^2, distances + stations
    covariance_distances  : (3, 3) mm^2, from the distance noise alone
    covariance_stations   : (3, 3) mm^2, from the station covariance alone (zeros if none)
    residuals             : (n,) mm, computed minus observed distance
    dof                   : n - 3
    s0                    : a-posteriori sd of unit weight (NaN when dof = 0)
    iterations            : Gauss-Newton iterations
    mirror                : True when the side rule chose between two mirror solutions
    """

    position: np.ndarray
    covariance: np.ndarray
    covariance_distances: np.ndarray
    covariance_stations: np.ndarray
    residuals: np.ndarray
    dof: int
    s0: float
    iterations: int
    mirror: bool

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.covariance), 0, None))


def trilaterate(stations: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Both solutions of the 3-station problem (paper eq. 1 with n = 3).

    Returns (p_plus, p_minus, h2): p_plus on the side of the normal (M2-M1) x (M3-M1), and the
    squared height h2 of the target above the stations' plane (negative: no real solution).
    """
    m1, m2, m3 = np.asarray(stations, dtype=float)
    ex = m2 - m1
    l12 = np.linalg.norm(ex)
    ex /= l12
    v = m3 - m1
    i = ex @ v
    ey = v - i * ex
    j = np.linalg.norm(ey)
    if j < COPLANAR_RATIO * max(l12, np.linalg.norm(v)):
        raise GeometryError("the three stations are collinear: the target is not determined")
    ey /= j
    ez = np.cross(ex, ey)
    x = (d[0] ** 2 - d[1] ** 2 + l12**2) / (2 * l12)
    y = (d[0] ** 2 - d[2] ** 2 + i**2 + j**2 - 2 * i * x) / (2 * j)
    h2 = d[0] ** 2 - x**2 - y**2
    h = np.sqrt(max(h2, 0.0))
    base = m1 + x * ex + y * ey
    return base + h * ez, base - h * ez, float(h2)


def _coplanar(stations: np.ndarray) -> tuple[bool, np.ndarray]:
    c = stations - stations.mean(axis=0)
    _, s, vt = np.linalg.svd(c)
    if s[1] < COPLANAR_RATIO * max(s[0], 1e-300):
        raise GeometryError("the stations are collinear: the target is not determined")
    return bool(len(stations) == 3 or s[2] < COPLANAR_RATIO * s[0]), vt[2]


def _linear_start(stations: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Differences of the squared equations (paper eq. 1) -> linear LSQ; needs 4 non-coplanar."""
    m0 = stations[0]
    a = 2.0 * (stations[1:] - m0)
    b = d[0] ** 2 - d[1:] ** 2 + np.sum(stations[1:] ** 2, axis=1) - m0 @ m0
    return np.linalg.lstsq(a, b, rcond=None)[0]


def locate(stations, distances, sigma, *, station_covariance=None, side=None, x0=None,
           max_iter: int = 50) -> TargetFix:
    """Locate one target from n >= 3 distances to known stations.

    stations           : (n, 3) mm
    distances, sigma   : (n,) mm
    station_covariance : (3n, 3n) mm^2 of the station coordinates (flat x1 y1 z1 x2 ...), or None
    side               : (3,) direction; with 3 (or coplanar) stations the target is taken on the
                         side of the stations' plane this direction points to. Default +z.
    x0                 : (3,) mm optional start for n > 3
    """
    st = np.asarray(stations, dtype=float)
    d = np.asarray(distances, dtype=float)
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), d.shape)
    n = len(st)
    if st.shape != (n, 3) or d.shape != (n,):
        raise InputError(f"need (n, 3) stations and n distances, got {st.shape} and {d.shape}")
    if n < 3:
        raise GeometryError(f"a target needs distances to at least 3 stations, got {n}")
    if np.any(~np.isfinite(d)) or np.any(d <= 0) or np.any(sig <= 0):
        raise InputError("distances and sigmas must be positive numbers")
    coplanar, normal = _coplanar(st)
    mirror = False
    side_v = np.array([0.0, 0.0, 1.0]) if side is None else np.asarray(side, dtype=float)
    if coplanar:
        # Mirror ambiguity: the two solutions are reflections in the stations' plane.
        k = _best_triangle(st)
        p_plus, p_minus, h2 = trilaterate(st[k], d[k])
        noise = 3.0 * 2.0 * float(np.max(sig)) * float(np.max(d)) * 4.0
        if h2 < -noise:
            raise GeometryError("the distances have no real solution (the spheres do not meet); "
                                f"height squared {h2:.6g} mm^2", hint="check the distances")
        cen = st.mean(axis=0)
        if abs(side_v @ normal) < 1e-9 * np.linalg.norm(side_v):
            raise GeometryError("the stated side is parallel to the stations' plane")
        x = p_plus if (p_plus - cen) @ side_v >= (p_minus - cen) @ side_v else p_minus
        mirror = True
    elif x0 is not None:
        x = np.asarray(x0, dtype=float).copy()
    else:
        x = _linear_start(st, d)
    w = 1.0 / sig**2
    it = 0
    if n > 3:
        for it in range(1, max_iter + 1):  # noqa: B007 - the iteration count is reported after the loop
            diff = x - st
            dist = np.linalg.norm(diff, axis=1)
            a = diff / dist[:, None]
            nm = a.T @ (w[:, None] * a)
            step = np.linalg.solve(nm, a.T @ (w * (d - dist)))
            x = x + step
            if np.max(np.abs(step)) < 1e-13 * max(float(np.max(d)), 1.0):
                break
    diff = x - st
    dist = np.linalg.norm(diff, axis=1)
    a = diff / dist[:, None]
    nm = a.T @ (w[:, None] * a)
    ev = np.linalg.eigvalsh(nm)
    if ev[0] <= 1e-12 * ev[-1]:
        raise GeometryError("the target lies in the stations' plane: its height is not determined")
    cov_d = np.linalg.inv(nm)
    cov_s = np.zeros((3, 3))
    if station_covariance is not None:
        k = station_gain(a, w, cov_d)
        cov_s = k @ np.asarray(station_covariance, dtype=float) @ k.T
    resid = dist - d
    dof = n - 3
    s0 = float(np.sqrt(np.sum(w * resid**2) / dof)) if dof > 0 else float("nan")
    return TargetFix(x, cov_d + cov_s, cov_d, cov_s, resid, dof, s0, it, mirror)


def _best_triangle(st: np.ndarray) -> np.ndarray:
    """The three stations spanning the largest triangle (the best-conditioned trilateration)."""
    n = len(st)
    best, area = np.array([0, 1, 2]), -1.0
    for a in range(n):
        for b in range(a + 1, n):
            for c in range(b + 1, n):
                ar = np.linalg.norm(np.cross(st[b] - st[a], st[c] - st[a]))
                if ar > area:
                    best, area = np.array([a, b, c]), ar
    return best


def station_gain(a: np.ndarray, w: np.ndarray, cov_d: np.ndarray) -> np.ndarray:
    """dT/dM (3, 3n): how station coordinate errors move the LSQ target.

    The normal equations A^T W r = 0 with r_i = |T - M_i| - d_i give, by implicit
    differentiation, dT = (A^T W A)^-1 A^T W B dM where row i of B holds a_i^T in M_i's columns
    (the term in dA/dM times the residuals is dropped: exact for consistent distances).
    """
    n = len(a)
    b = np.zeros((n, 3 * n))
    for i in range(n):
        b[i, 3 * i:3 * i + 3] = a[i]
    return cov_d @ a.T @ (w[:, None] * b)


def target_covariances(stations: np.ndarray, targets: np.ndarray, sigma_d: float,
                       station_covariance: np.ndarray | None = None) -> np.ndarray:
    """Design analysis: covariance (G, 3, 3) of targets (G, 3) seen by all stations (n, 3).

    Vectorised over targets; the same model as :func:`locate` at the true positions.
    """
    st = np.asarray(stations, dtype=float)
    diff = targets[:, None, :] - st[None, :, :]                      # (G, n, 3)
    a = diff / np.linalg.norm(diff, axis=2)[..., None]
    nm = np.einsum("gni,gnj->gij", a, a) / sigma_d**2
    cov_d = np.linalg.inv(nm)
    if station_covariance is None:
        return cov_d
    g, n = a.shape[:2]
    b = np.zeros((g, n, 3 * n))
    for i in range(n):
        b[:, i, 3 * i:3 * i + 3] = a[:, i]
    k = np.einsum("gij,gnj,gnk->gik", cov_d, a, b) / sigma_d**2      # (G, 3, 3n)
    return cov_d + np.einsum("gik,kl,gjl->gij", k, station_covariance, k)
