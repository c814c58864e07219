"""Seven-parameter Helmert transformation (IOGP Guidance Note 7-2).

``X_t = (1 + s) R X_s + T`` with rotations rx, ry, rz in rad and s dimensionless
(1e-6 = 1 ppm). Two sign conventions: ``pv`` position vector (EPSG 9606/1033, IERS) and
``cf`` coordinate frame (EPSG 9607/1032) whose rotation matrix is the transpose of pv's.
``exact=False`` uses the EPSG small-angle matrix; ``exact=True`` the full rotation matrix
(PROJ ``exact``: coordinate frame Rz(-rz) Ry(-ry) Rx(-rx), position vector its transpose).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.errors import GeometryError, InputError

ARCSEC = np.pi / (180.0 * 3600.0)
CONVENTIONS = ("pv", "cf")


@dataclass(frozen=True)
class Helmert:
    """Parameters: t (3,) in the coordinate unit, r (3,) rad, s dimensionless."""

    t: np.ndarray
    r: np.ndarray
    s: float
    convention: str = "pv"
    exact: bool = False
    pivot: np.ndarray | None = None  # Molodensky-Badekas (EPSG 1034): X_t = X_p + (1+s) R (X_s - X_p) + T

    def __post_init__(self) -> None:
        if self.pivot is not None:
            object.__setattr__(self, "pivot", np.asarray(self.pivot, dtype=float).reshape(3))
        if self.convention not in CONVENTIONS:
            raise InputError(f"unknown Helmert convention {self.convention!r}", hint="use 'pv' or 'cf'")
        object.__setattr__(self, "t", np.asarray(self.t, dtype=float).reshape(3))
        object.__setattr__(self, "r", np.asarray(self.r, dtype=float).reshape(3))

    def matrix(self) -> np.ndarray:
        return rotation_matrix(self.r, self.convention, self.exact)

    def apply(self, points) -> np.ndarray:
        """points : (N, 3) or (3,) -> transformed, same shape."""
        X = np.asarray(points, dtype=float)
        P = np.zeros(3) if self.pivot is None else self.pivot
        out = P + (1.0 + self.s) * (X.reshape(-1, 3) - P) @ self.matrix().T + self.t
        return out.reshape(X.shape)

    def at_epoch(self, dt, dr, ds: float, t0: float, epoch: float) -> Helmert:
        """Time-dependent Helmert (EPSG 1053/1056): each parameter p + rate * (epoch - t0), years."""
        k = float(epoch) - float(t0)
        return Helmert(
            self.t + k * np.asarray(dt, dtype=float),
            self.r + k * np.asarray(dr, dtype=float),
            self.s + k * float(ds),
            self.convention,
            self.exact,
            self.pivot,
        )

    def with_convention(self, convention: str) -> Helmert:
        """The same transformation expressed in the other convention (rotations negated)."""
        if convention == self.convention:
            return self
        return Helmert(self.t, -self.r, self.s, convention, self.exact, self.pivot)


def rotation_matrix(r, convention: str = "pv", exact: bool = False) -> np.ndarray:
    rx, ry, rz = np.asarray(r, dtype=float).reshape(3)
    if convention not in CONVENTIONS:
        raise InputError(f"unknown Helmert convention {convention!r}", hint="use 'pv' or 'cf'")
    if exact:
        # PROJ 'exact': the coordinate-frame matrix is Rz(-rz) Ry(-ry) Rx(-rx) (frame
        # rotations); position vector is its transpose (PROJ helmert.c), so it agrees with the
        # small-angle matrices to first order.
        R_cf = _frame_rotations(rx, ry, rz)
        return R_cf.T if convention == "pv" else R_cf
    R_pv = np.array([[1.0, -rz, ry], [rz, 1.0, -rx], [-ry, rx, 1.0]])
    return R_pv if convention == "pv" else R_pv.T


def _frame_rotations(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, sx], [0, -sx, cx]])
    Ry = np.array([[cy, 0, -sy], [0, 1, 0], [sy, 0, cy]])
    Rz = np.array([[cz, sz, 0], [-sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def estimate(source, target, convention: str = "pv", exact: bool = False, iterations: int = 20) -> Helmert:
    """Least-squares Helmert parameters mapping source (N, 3) onto target (N, 3), N >= 3.

    Gauss-Newton on centred coordinates (for conditioning at geocentric scale).
    """
    Xs = np.asarray(source, dtype=float)
    Xt = np.asarray(target, dtype=float)
    if Xs.shape != Xt.shape or Xs.ndim != 2 or Xs.shape[1] != 3:
        raise InputError("source and target must both be (N, 3)")
    if len(Xs) < 3:
        raise GeometryError(f"{len(Xs)} point(s): a Helmert estimate needs at least 3")
    c = Xs.mean(axis=0)
    A = Xs - c
    if np.linalg.svd(A, compute_uv=False)[1] < 1e-9 * np.abs(A).max():
        raise GeometryError("the source points are collinear: rotations are not determined")
    p = np.zeros(7)  # T' (3), r (3), s ; T' = (1+s) R c + T
    for _ in range(iterations):
        R = rotation_matrix(p[3:6], convention, exact)
        model = (1.0 + p[6]) * A @ R.T + p[:3]
        res = (Xt - model).ravel()
        J = np.zeros((res.size, 7))
        J[:, :3] = np.tile(np.eye(3), (len(A), 1))
        for k in range(3):
            h = 1e-7
            dp = np.zeros(3)
            dp[k] = h
            r_plus = rotation_matrix(p[3:6] + dp, convention, exact)
            dR = (r_plus - rotation_matrix(p[3:6] - dp, convention, exact)) / (2 * h)
            J[:, 3 + k] = ((1.0 + p[6]) * A @ dR.T).ravel()
        J[:, 6] = (A @ R.T).ravel()
        step, *_ = np.linalg.lstsq(J, res, rcond=None)
        p += step
        if np.all(np.abs(step[3:]) < 1e-16) and np.all(np.abs(step[:3]) < 1e-12 * (1 + np.abs(c).max())):
            break
    R = rotation_matrix(p[3:6], convention, exact)
    T = p[:3] - (1.0 + p[6]) * R @ c
    return Helmert(T, p[3:6], float(p[6]), convention, exact)
