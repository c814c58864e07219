"""Best fit of a station to common points (docs/methods.md §3).

Minimises ``sum_i w_i ||b_i - (s R a_i + t)||^2`` with ``a`` measured (station frame) and
``b`` nominal (target frame). Closed form after Arun 1987 / Horn 1987 / Umeyama 1991 with the
determinant guard; a 4-DOF closed form when a level (up vector) is given; and a
Gauss-Newton/LM solve when individual degrees of freedom are locked.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fieldcal.core.tolerance import Tolerance, judge
from fieldcal.core.transforms import Transform, rotation_aligning
from fieldcal.errors import GeometryError, InputError

ALL_DOF = ("tx", "ty", "tz", "rx", "ry", "rz", "s")
RIGID_DOF = ("tx", "ty", "tz", "rx", "ry", "rz")
LEVEL_DOF = ("tx", "ty", "tz", "rz")

# Relative size of the second principal spread below which a point set counts as collinear.
COLLINEAR_RATIO = 1e-6
COLLINEAR_ABS_MM = 1e-3


@dataclass(frozen=True)
class FitResult:
    """Outcome of a best fit; residual ``e_i = T(a_i) - b_i`` in the target frame, mm.

    transform   : T_target_from_station
    names       : all point names (used and excluded), in input order
    residuals   : (N, 3) mm, signed per axis
    norms       : (N,) mm
    used        : (N,) bool, False for excluded points
    rms, max_abs: over the used points, mm
    n_points    : number of used points
    dof         : redundancy, 3 * n_points - number of free parameters
    free        : the free parameters (subset of ALL_DOF)
    outcome     : 'pass' | 'warn' | 'fail'
    """

    transform: Transform
    names: tuple[str, ...]
    residuals: np.ndarray
    norms: np.ndarray
    used: np.ndarray
    rms: float
    max_abs: float
    n_points: int
    dof: int
    free: tuple[str, ...]
    outcome: str
    tolerance: Tolerance = field(default_factory=Tolerance)
    up: tuple[float, float, float] | None = None

    def residual_table(self) -> list[dict]:
        return [
            {"point": n, "dx": float(r[0]), "dy": float(r[1]), "dz": float(r[2]), "d": float(d), "used": bool(u)}
            for n, r, d, u in zip(self.names, self.residuals, self.norms, self.used)
        ]


def _repeated(names) -> list[str]:
    """The names that occur more than once, sorted (one pass: linear in the names)."""
    seen: set = set()
    dups: set = set()
    for n in names:
        if n in seen:
            dups.add(n)
        seen.add(n)
    return sorted(dups)


def _check_inputs(names, measured, nominal, weights):
    a = np.asarray(measured, dtype=float)
    b = np.asarray(nominal, dtype=float)
    names = tuple(str(n) for n in names)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"measured {a.shape} and nominal {b.shape} must both be (N, 3)")
    if len(names) != len(a):
        raise InputError(f"{len(names)} names for {len(a)} points")
    dups = _repeated(names)
    if dups:
        raise InputError(f"duplicate point names: {', '.join(dups)}")
    finite = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)  # one pass, not one per point
    bad = [] if finite.all() else [n for n, ok in zip(names, finite.tolist()) if not ok]
    if bad:
        raise InputError(f"non-finite coordinates (NaN or inf) for: {', '.join(bad)}")
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if len(w) != len(a) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InputError("weights must be one finite non-negative number per point")
    return names, a, b, w


def _kabsch(a, b, w, with_scale: bool):
    """Weighted Umeyama 1991: returns R, t, s with the determinant guard (eq. 39-42)."""
    W = w / w.sum()
    a_bar = W @ a
    b_bar = W @ b
    A = a - a_bar
    B = b - b_bar
    H = (A * W[:, None]).T @ B  # sum w a' b'^T
    U, S, Vt = np.linalg.svd(H)
    V = Vt.T
    d = np.sign(np.linalg.det(V @ U.T)) or 1.0
    D = np.diag([1.0, 1.0, d])
    R = V @ D @ U.T
    s = 1.0
    if with_scale:
        var_a = float(W @ np.sum(A * A, axis=1))
        s = float(np.sum(S * np.diag(D)) / var_a)
    t = b_bar - s * R @ a_bar
    return R, t, s


def rotation_fit(a, b, weights=None) -> tuple[np.ndarray, float]:
    """Wahba's problem: the rotation R minimising sum w ||b_i - R a_i||^2 (no translation).

    a, b : (N, 3); returns (R, rssd) with rssd = sqrt(sum w ||b_i - R a_i||^2).
    Equals scipy's Rotation.align_vectors(b, a). Needs two non-parallel vectors.
    """
    a = np.asarray(a, dtype=float).reshape(-1, 3)
    b = np.asarray(b, dtype=float).reshape(-1, 3)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=float)
    H = (a * w[:, None]).T @ b
    if np.linalg.svd(a, compute_uv=False)[1] < COLLINEAR_RATIO * max(np.abs(a).max(), 1e-300):
        raise GeometryError("the vectors are (anti)parallel: the rotation is not determined")
    U, _, Vt = np.linalg.svd(H)
    V = Vt.T
    d = np.sign(np.linalg.det(V @ U.T)) or 1.0
    R = V @ np.diag([1.0, 1.0, d]) @ U.T
    rssd = float(np.sqrt(np.sum(w * np.sum((b - a @ R.T) ** 2, axis=1))))
    return R, rssd


def _planar(a_lev, b, w, with_scale: bool):
    """Rotation about z (and optional scale) for station points already levelled."""
    W = w / w.sum()
    a_bar = W @ a_lev
    b_bar = W @ b
    A = (a_lev - a_bar)[:, :2]
    B = (b - b_bar)[:, :2]
    c = float(np.sum(W * (A[:, 0] * B[:, 0] + A[:, 1] * B[:, 1])))
    sn = float(np.sum(W * (A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0])))
    theta = np.arctan2(sn, c)
    Rz = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 1.0]])
    s = 1.0
    if with_scale:
        full_a = a_lev - a_bar
        s = float(np.hypot(c, sn) + np.sum(W * full_a[:, 2] * (b - b_bar)[:, 2])) / float(
            W @ np.sum(full_a * full_a, axis=1)
        )
    t = b_bar - s * Rz @ a_bar
    return Rz, t, s


def _euler_xyz(R):
    """Angles (rx, ry, rz) with R = Rz(rz) Ry(ry) Rx(rx): the parametrisation of locked fits."""
    ry = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    rx = np.arctan2(R[2, 1], R[2, 2])
    rz = np.arctan2(R[1, 0], R[0, 0])
    return np.array([rx, ry, rz])


def _matrix_xyz(rx, ry, rz):
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _locked_fit(a, b, w, free, initial: Transform, start: Transform):
    """Least squares over the free parameters; locked ones keep the values of ``initial``."""
    from scipy.optimize import (
        least_squares,  # lazy import: scipy only for fits with locked DOF
    )

    p0_init = np.concatenate([initial.t, _euler_xyz(initial.R), [initial.scale]])
    p0_start = np.concatenate([start.t, _euler_xyz(start.R), [start.scale]])
    mask = np.array([d in free for d in ALL_DOF])
    base = p0_init.copy()
    sw = np.sqrt(w)

    def unpack(x):
        p = base.copy()
        p[mask] = x
        return p

    def resid(x):
        p = unpack(x)
        R = _matrix_xyz(*p[3:6])
        return ((p[6] * a @ R.T + p[:3] - b) * sw[:, None]).ravel()

    best = None
    for x0 in (p0_start[mask], p0_init[mask]):
        sol = least_squares(resid, x0, method="lm" if mask.sum() <= 3 * len(a) else "trf", xtol=1e-15, ftol=1e-15,
                            gtol=1e-15)
        if best is None or sol.cost < best.cost:
            best = sol
    p = unpack(best.x)
    return _matrix_xyz(*p[3:6]), p[:3], float(p[6])


def _check_geometry(names, pts, used_names, planar_only: bool):
    centred = pts - pts.mean(axis=0)
    if planar_only:
        centred = centred[:, :2]
    sv = np.linalg.svd(centred, compute_uv=False)
    spread = sv[0] if planar_only else (sv[1] if len(sv) > 1 else 0.0)
    if spread < COLLINEAR_ABS_MM or spread < COLLINEAR_RATIO * max(sv[0], 1e-300):
        what = "coincide horizontally" if planar_only else "are (nearly) collinear"
        raise GeometryError(
            f"points {', '.join(used_names)} {what}: the fit is not determined",
            hint="use at least 3 well-spread, non-collinear points",
        )


def fit(
    names,
    measured,
    nominal,
    *,
    weights=None,
    free=RIGID_DOF,
    up=None,
    exclude=(),
    tolerance: Tolerance | None = None,
    initial: Transform | None = None,
) -> FitResult:
    """Locate a station: T_target_from_station from common points.

    names    : N point names
    measured : (N, 3) mm, station frame
    nominal  : (N, 3) mm, target frame
    weights  : (N,) >= 0, default 1
    free     : free parameters, subset of ('tx','ty','tz','rx','ry','rz','s'); the others are
               locked at the values of ``initial`` (default identity)
    up       : gravity-up direction in the station frame; with it rx, ry are fixed by gravity
               and only tx, ty, tz, rz (and s if free) are solved (docs/methods.md §3, 4-DOF fit)
    exclude  : names left out of the fit; they still get residuals
    """
    names, a, b, w = _check_inputs(names, measured, nominal, weights)
    if len(a) and max(np.abs(a).max(), np.abs(b).max()) > 1e150:
        raise GeometryError("coordinates beyond 1e150 mm cannot be fitted in double precision",
                            hint="check the units and the columns")
    tolerance = tolerance or Tolerance()
    unknown_dof = [d for d in free if d not in ALL_DOF]
    if unknown_dof:
        raise InputError(f"unknown degrees of freedom: {', '.join(unknown_dof)}", hint="use tx,ty,tz,rx,ry,rz,s")
    free = tuple(d for d in ALL_DOF if d in set(free))
    missing = [n for n in exclude if n not in names]
    if missing:
        raise InputError(f"excluded points not in the fit: {', '.join(missing)}")
    used = np.array([n not in set(exclude) and wi > 0 for n, wi in zip(names, w)])
    used_names = [n for n, u in zip(names, used) if u]
    if used.sum() < 3:
        raise GeometryError(
            f"{int(used.sum())} usable point(s) ({', '.join(used_names) or 'none'}): a best fit needs at least 3",
            hint="measure more common points or exclude fewer",
        )
    au, bu, wu = a[used], b[used], w[used]
    initial = initial or Transform.identity()
    with_scale = "s" in free

    if up is not None:
        u = np.asarray(up, dtype=float)
        if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) < 1e-12:
            raise GeometryError("the level (up vector) must be a finite non-zero 3-vector")
        u = u / np.linalg.norm(u)
        R_lev = rotation_aligning(u, [0.0, 0.0, 1.0])
        a_lev = au @ R_lev.T
        _check_geometry(names, a_lev, used_names, planar_only=True)
        free = tuple(d for d in free if d not in ("rx", "ry"))
        if set(free) - {"s"} == set(LEVEL_DOF):
            Rz, t, s = _planar(a_lev, bu, wu, with_scale)
        else:
            Rz0, t0, s0 = _planar(a_lev, bu, wu, with_scale)
            init_lev = Transform(_matrix_xyz(0, 0, _euler_xyz(initial.R)[2]), initial.t, initial.scale)
            Rz, t, s = _locked_fit(a_lev, bu, wu, free, init_lev, Transform(Rz0, t0, s0))
        T = Transform(Rz @ R_lev, t, s)
        up_out = tuple(float(x) for x in u)
    elif not {"tx", "ty", "tz"} & set(free) and {"rx", "ry", "rz"} <= set(free) and not with_scale:
        # translation locked, rotation free: Wahba about the locked translation, closed form
        R, _ = rotation_fit(initial.scale * au, bu - initial.t, wu)
        T = Transform(R, initial.t, initial.scale)
        up_out = None
    else:
        _check_geometry(names, au, used_names, planar_only=False)
        if set(free) - {"s"} == set(RIGID_DOF):
            R, t, s = _kabsch(au, bu, wu, with_scale)
        else:
            R0, t0, s0 = _kabsch(au, bu, wu, with_scale)
            R, t, s = _locked_fit(au, bu, wu, free, initial, Transform(R0, t0, s0))
        T = Transform(R, t, s)
        up_out = None

    e = T.apply(a) - b
    norms = np.linalg.norm(e, axis=1)
    rms = float(np.sqrt(np.mean(norms[used] ** 2)))
    max_abs = float(norms[used].max())
    if not (np.isfinite(rms) and np.all(np.isfinite(T.R)) and np.all(np.isfinite(T.t))):
        raise GeometryError("the fit overflowed (coordinates too large to square in double precision)",
                            hint="check the units and the columns of the files")
    n_free = len(free)
    return FitResult(
        transform=T,
        names=names,
        residuals=e,
        norms=norms,
        used=used,
        rms=rms,
        max_abs=max_abs,
        n_points=int(used.sum()),
        dof=int(3 * used.sum() - n_free),
        free=free,
        outcome=judge(tolerance, rms=rms, max_abs=max_abs),
        tolerance=tolerance,
        up=up_out,
    )
