"""How well a best fit's geometry determines the points that use it (docs/operator.md).

A best fit on nearly collinear (or, for a level fit, nearly coincident) points passes its
residual tolerance and still leaves a rotation almost free: a target away from the points is
moved by that rotation times its distance. This module linearises the fit at its solution:

    p' = p + tau + omega x p (+ ds p)

with the free parameters of the fit (tx, ty, tz, rx, ry, rz, s), in the target frame about the
centroid of the fit points. With point errors of sigma per coordinate the parameter covariance
is sigma^2 (J^T J)^-1 and the predicted error of a target q is
sqrt(sigma^2 trace(J_q (J^T J)^-1 J_q^T)) (first order; docs/operator.md has a worked case).

The condition number is that of J^T J with the rotation (and scale) columns expressed in mm at
the RMS radius L of the fit points (so all parameters are lengths at the scale of the set):
about 1 to 3 for well-spread points, L / (spread across the line) for a line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# sigma per coordinate used when the fit has no redundancy to estimate it, and its floor: a
# laser tracker's point uncertainty at hall ranges is about 0.01 mm
SIGMA_FLOOR_MM = 0.01
# condition number above which the fit's geometry is reported as ill-conditioned
COND_WARN = 1000.0
ORDER = ("tx", "ty", "tz", "rx", "ry", "rz", "s")


@dataclass(frozen=True)
class Conditioning:
    """condition: of the scaled normal matrix; sigma_mm: the point error used; worst_point and
    predicted_mm: the target (farthest in error) and its predicted 1-sigma error, mm."""

    condition: float
    sigma_mm: float
    worst_point: str | None
    predicted_mm: float
    fit_points_mm: float    # the largest predicted error at the fit points themselves

    def warns(self, tol_mm: float | None = None) -> bool:
        if not np.isfinite(self.condition) or self.condition > COND_WARN:
            return True
        return tol_mm is not None and self.predicted_mm > tol_mm

    def text(self) -> str:
        where = f" at {self.worst_point}" if self.worst_point else ""
        cond = f"{self.condition:.3g}" if np.isfinite(self.condition) else "infinite"
        return (f"ill-conditioned fit geometry (condition {cond}): predicted error{where} "
                f"{self.predicted_mm:.3g} mm for {self.sigma_mm:.3g} mm point errors")


def _jacobian(p: np.ndarray, free: tuple[str, ...], L: float) -> np.ndarray:
    cols = []
    for d in free:
        if d in ("tx", "ty", "tz"):
            c = np.zeros_like(p)
            c[:, "xyz".index(d[1])] = 1.0
        elif d == "rx":
            c = np.stack([0 * p[:, 0], -p[:, 2], p[:, 1]], axis=1) / L
        elif d == "ry":
            c = np.stack([p[:, 2], 0 * p[:, 0], -p[:, 0]], axis=1) / L
        elif d == "rz":
            c = np.stack([-p[:, 1], p[:, 0], 0 * p[:, 0]], axis=1) / L
        else:  # s
            c = p / L
        cols.append(c.reshape(-1))
    return np.stack(cols, axis=1)


def conditioning(fit_xyz, target_names, target_xyz, free, residuals=None, dof: int = 0) -> Conditioning:
    """fit_xyz (n, 3) and target_xyz (m, 3) mm in one frame (the fit's target frame); free: the
    fit's free parameters; residuals (n, 3) mm and dof (redundancy) estimate sigma."""
    a = np.asarray(fit_xyz, dtype=float)
    q = np.asarray(target_xyz, dtype=float).reshape(-1, 3)
    free = tuple(d for d in ORDER if d in set(free))
    c = a.mean(axis=0)
    pa, pq = a - c, q - c
    L = float(np.sqrt(np.mean(np.sum(pa**2, axis=1)))) or 1.0
    sigma = SIGMA_FLOOR_MM
    if residuals is not None and dof > 0:
        sigma = max(SIGMA_FLOOR_MM, float(np.sqrt(np.sum(np.asarray(residuals, float) ** 2) / dof)))
    J = _jacobian(pa, free, L)
    N = J.T @ J
    ev = np.linalg.eigvalsh(N)
    cond = float(np.sqrt(ev[-1] / ev[0])) if ev[0] > ev[-1] * 1e-30 else float("inf")
    if not np.isfinite(cond):
        return Conditioning(cond, sigma, None, float("inf"), float("inf"))
    C = sigma**2 * np.linalg.inv(N)

    def pred(p):
        Jp = _jacobian(p, free, L).reshape(len(p), 3, len(free))
        return np.sqrt(np.einsum("nij,jk,nik->n", Jp, C, Jp))
    at_fit = float(pred(pa).max())
    if len(pq):
        e = pred(pq)
        k = int(np.argmax(e))
        return Conditioning(cond, sigma, str(list(target_names)[k]), float(e[k]), at_fit)
    return Conditioning(cond, sigma, None, at_fit, at_fit)


def of_fit(res, nominal_xyz, target_names, target_station_xyz) -> Conditioning:
    """conditioning() of a bestfit.FitResult: its used nominal points, and targets given in the
    station frame (mapped by the fit's transform), with the fit's residuals and redundancy."""
    used = np.asarray(res.used, dtype=bool)
    q = np.asarray(target_station_xyz, dtype=float).reshape(-1, 3)
    q = res.transform.apply(q) if len(q) else q
    return conditioning(np.asarray(nominal_xyz, float)[used], list(target_names), q, res.free,
                        np.asarray(res.residuals)[used], res.dof)
