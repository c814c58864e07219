"""First-order uncertainty of the seed methods' chains (docs/uncertainty.md).

Every uncertain quantity is carried as a :class:`Linear`: its value and its sensitivity to a
set of named, independent, standard-normal error sources (a shot's three readings, a station's
level reading, an upstream field). A step of a chain is any function of values; it is
linearised by central differences (GUM, JCGM 100 sec. 5.1.2: the first-order Taylor series)
and the sensitivities are pushed through it, so correlations between points that share a
source (the same level, the same best fit, the same field) are kept exactly to first order.

Sources:
- a shot (one reading of Hz, V, D, independent errors per reading, sigmas from the
  instrument model at that range and zenith angle);
- a level reading (two tilt errors perpendicular to up, each ``sigma_level_rad``);
- a published field (its full covariance, factored).

Building blocks (each the very function a procedure step evaluates): the frame from a level
and TB1/TB2 (fieldcal.core.frames), a best fit (fieldcal.core.bestfit), the mean of rounds.
Lengths mm, angles rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from fieldcal.core.bestfit import fit
from fieldcal.core.frames import frame_from_level_and_points
from fieldcal.errors import GeometryError, InputError

# Relative central-difference step; an absolute floor for values near zero (unit vectors).
_REL_STEP = 1e-7
_ABS_STEP = 1e-7


@dataclass(frozen=True)
class Linear:
    """A vector quantity to first order: ``value + sum_s sens[s] @ z_s`` with ``z_s ~ N(0, I)``.

    value : (k,)
    sens  : source id -> (k, m_s) sensitivity to that source's standard-normal errors
    """

    value: np.ndarray
    sens: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        v = np.asarray(self.value, dtype=float).reshape(-1)
        object.__setattr__(self, "value", v)
        s = {}
        for k, m in self.sens.items():
            m = np.asarray(m, dtype=float)
            if m.ndim != 2 or m.shape[0] != len(v):
                m = m.reshape(len(v), -1)
            s[k] = m
        object.__setattr__(self, "sens", s)

    def cov(self) -> np.ndarray:
        """(k, k) covariance, mm^2 (or the units of value squared)."""
        c = np.zeros((len(self.value), len(self.value)))
        for m in self.sens.values():
            c += m @ m.T
        return c

    def sigma(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov()), 0.0, None))

    def part(self, rows) -> Linear:
        """The sub-vector ``value[rows]`` with its sensitivities."""
        idx = np.asarray(rows, dtype=int)
        return Linear(self.value[idx], {k: m[idx] for k, m in self.sens.items()})

    def to_json(self) -> dict:
        return {"value": self.value.tolist(), "sens": {k: m.tolist() for k, m in self.sens.items()}}

    @classmethod
    def from_json(cls, d: dict) -> Linear:
        return cls(np.array(d["value"], dtype=float), {k: np.array(m, dtype=float) for k, m in d["sens"].items()})


def exact(value) -> Linear:
    """A quantity without uncertainty (an assigned value)."""
    return Linear(np.asarray(value, dtype=float))


def stack(parts: Sequence[Linear]) -> Linear:
    """Concatenate quantities (their common sources stay shared)."""
    value = np.concatenate([p.value for p in parts]) if parts else np.zeros(0)
    keys = []
    for p in parts:
        keys.extend(k for k in p.sens if k not in keys)
    sens = {}
    for k in keys:
        blocks = []
        width = next(p.sens[k].shape[1] for p in parts if k in p.sens)
        for p in parts:
            blocks.append(p.sens[k] if k in p.sens else np.zeros((len(p.value), width)))
        sens[k] = np.vstack(blocks)
    return Linear(value, sens)


def difference(a: Linear, b: Linear) -> Linear:
    """a - b, their shared sources cancelling."""
    keys = list(a.sens) + [k for k in b.sens if k not in a.sens]
    sens = {}
    for k in keys:
        w = (a.sens[k] if k in a.sens else b.sens[k]).shape[1]
        sens[k] = a.sens.get(k, np.zeros((len(a.value), w))) - b.sens.get(k, np.zeros((len(b.value), w)))
    return Linear(a.value - b.value, sens)


def split(q: Linear, size: int = 3) -> list[Linear]:
    """A stacked quantity back into parts of ``size`` (points)."""
    return [q.part(range(i, i + size)) for i in range(0, len(q.value), size)]


def cross_cov(a: Linear, b: Linear) -> np.ndarray:
    """(ka, kb) covariance between two quantities through their shared sources."""
    c = np.zeros((len(a.value), len(b.value)))
    for k, m in a.sens.items():
        if k in b.sens:
            c += m @ b.sens[k].T
    return c


def jacobian(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of ``fn`` at ``x`` (k, n)."""
    x = np.asarray(x, dtype=float)
    y0 = np.asarray(fn(x), dtype=float).reshape(-1)
    J = np.empty((len(y0), len(x)))
    for j in range(len(x)):
        h = max(_ABS_STEP, _REL_STEP * abs(x[j]))
        xp = x.copy()
        xm = x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (np.asarray(fn(xp), dtype=float).reshape(-1) - np.asarray(fn(xm), dtype=float).reshape(-1)) / (2 * h)
    return J


def propagate(fn: Callable[[np.ndarray], np.ndarray], inp: Linear) -> Linear:
    """``fn(inp)`` to first order: value fn(x), sensitivities J @ sens (JCGM 100 eq. 13)."""
    y = np.asarray(fn(inp.value), dtype=float).reshape(-1)
    if not inp.sens:
        return Linear(y)
    J = jacobian(fn, inp.value)
    return Linear(y, {k: J @ m for k, m in inp.sens.items()})


def mean(parts: Sequence[Linear]) -> Linear:
    """The mean of equally-sized quantities (the mean of rounds): linear, exact."""
    n = len(parts)
    if n == 0:
        raise InputError("a mean needs at least one round")
    s = stack(parts)
    k = len(parts[0].value)
    A = np.tile(np.eye(k), n) / n
    return Linear(A @ s.value, {key: A @ m for key, m in s.sens.items()})


# --------------------------------------------------------------------------- sources

def spherical_jacobian(p_station) -> np.ndarray:
    """(N, 3, 3): d(x, y, z)/d(Hz, V, D) at Cartesian points (station frame, mm).

    Hz counter-clockwise from +x, V the zenith angle (docs/uncertainty.md, docs/methods.md §2).
    """
    p = np.asarray(p_station, dtype=float).reshape(-1, 3)
    d = np.linalg.norm(p, axis=1)
    hz = np.arctan2(p[:, 1], p[:, 0])
    v = np.arccos(np.clip(p[:, 2] / np.where(d > 0, d, 1.0), -1.0, 1.0))
    sv, cv, sh, ch = np.sin(v), np.cos(v), np.sin(hz), np.cos(hz)
    J = np.empty((len(p), 3, 3))
    J[:, :, 0] = np.column_stack([-d * sv * sh, d * sv * ch, np.zeros_like(d)])
    J[:, :, 1] = np.column_stack([d * cv * ch, d * cv * sh, -d * sv])
    J[:, :, 2] = np.column_stack([sv * ch, sv * sh, cv])
    return J


def reading_sigmas(model, p_station) -> np.ndarray:
    """(N, 3) sigma_Hz (rad), sigma_V (rad), sigma_D (mm) of shots at these station points."""
    p = np.asarray(p_station, dtype=float).reshape(-1, 3)
    d = np.linalg.norm(p, axis=1)
    if np.any(d <= 0):
        raise GeometryError("a shot at the station's origin has no direction")
    v = np.arccos(np.clip(p[:, 2] / d, -1.0, 1.0))
    s_hz, s_v, s_d = model.sigmas(d, v)
    return np.column_stack([np.broadcast_to(s_hz, d.shape), np.broadcast_to(s_v, d.shape),
                            np.broadcast_to(s_d, d.shape)])


def shot_covariance(model, p_station) -> np.ndarray:
    """(N, 3, 3) mm^2: Cartesian covariance of single shots, J diag(sigma^2) J^T."""
    J = spherical_jacobian(p_station)
    s = reading_sigmas(model, p_station)
    Js = J * s[:, None, :]
    return Js @ np.transpose(Js, (0, 2, 1))


def shot(model, p_station, source: str) -> Linear:
    """One measured point (station frame) with its own reading errors as source ``source``."""
    p = np.asarray(p_station, dtype=float).reshape(3)
    J = spherical_jacobian(p)[0]
    s = reading_sigmas(model, p)[0]
    return Linear(p, {source: J * s[None, :]})


def level(model, up, source: str) -> Linear:
    """A level reading: unit up, two tilt errors perpendicular to it, each sigma_level_rad."""
    u = np.asarray(up, dtype=float).reshape(3)
    n = np.linalg.norm(u)
    if not np.isfinite(n) or n < 1e-12:
        raise GeometryError("the level (up vector) must be a finite non-zero 3-vector")
    u = u / n
    e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    s = float(model.sigma_level_rad)
    return Linear(u, {source: s * np.column_stack([e1, e2])} if s > 0 else {})


def from_covariance(value, cov, source: str) -> Linear:
    """A quantity with a known covariance (e.g. a published field) as one source."""
    value = np.asarray(value, dtype=float).reshape(-1)
    c = np.asarray(cov, dtype=float).reshape(len(value), len(value))
    c = (c + c.T) / 2
    w, V = np.linalg.eigh(c)
    if w.min(initial=0.0) < -1e-9 * max(w.max(initial=0.0), 1e-30):
        raise InputError(f"covariance of {source} is not positive semi-definite")
    w = np.clip(w, 0.0, None)
    keep = w > 1e-16 * max(w.max(initial=0.0), 1e-300)
    return Linear(value, {source: V[:, keep] * np.sqrt(w[keep])} if keep.any() else {})


# --------------------------------------------------------------------------- chain blocks

def level_frame_points(up: Linear, tb1: Linear, tb2: Linear, points: Sequence[Linear], origin) -> list[Linear]:
    """Points in the assembly frame built from a level and TB1/TB2 (docs/methods.md §4), one round."""
    origin = np.asarray(origin, dtype=float)
    n = len(points)
    inp = stack([up, tb1, tb2, *points])

    def fn(x):
        fr = frame_from_level_and_points(x[0:3], x[3:6], x[6:9], origin)
        return fr.transform.apply(x[9:].reshape(n, 3)).reshape(-1)

    return split(propagate(fn, inp))


def _rotvec(R) -> np.ndarray:
    """Rotation vector (rad) of a rotation matrix: the SO(3) log map, for angles below pi.

    Used on R R0^T, a rotation within micro-radians of the identity, where it is exact to
    rounding; numpy only, so a run does not import scipy.spatial (about 0.3 s) for it.
    """
    R = np.asarray(R, dtype=float)
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # sin(a) axis
    s = float(np.linalg.norm(v))
    a = float(np.arctan2(s, 0.5 * (np.trace(R) - 1.0)))
    return v * (a / s) if s > 1e-300 else v


def fitted_points(measured: Sequence[Linear], nominal: Sequence[Linear], targets: Sequence[Linear],
                  names: Sequence[str], up: Linear | None = None, **fit_kw) -> tuple[list[Linear], Linear]:
    """Locate a station by best fit of ``measured`` onto ``nominal``, apply it to ``targets``.

    Returns (targets in the nominal frame, pose). The pose is (tx, ty, tz, wx, wy, wz): the
    translation (mm) and the rotation vector (rad) of R R0^T, R0 the fitted rotation, so its
    6x6 covariance is the fit's covariance with small rotations about the target frame's axes.
    ``fit_kw`` are passed to bestfit.fit (free, exclude, weights): the same estimator as the step.
    """
    n, m = len(measured), len(targets)
    parts = [*measured, *nominal, *targets] + ([up] if up is not None else [])
    inp = stack(parts)
    names = list(names)
    x = inp.value
    k_t = 6 * n  # first column of the targets in the stacked input
    cols_fit = np.r_[0:k_t, k_t + 3 * m:len(x)]  # the columns the fit itself depends on
    R0 = {}

    def pose(xf):
        """(tx, ty, tz, wx, wy, wz, scale) of the fit of these inputs, and its transform."""
        a = xf[: 3 * n].reshape(n, 3)
        b = xf[3 * n: 6 * n].reshape(n, 3)
        u = xf[6 * n:] if up is not None else None
        T = fit(names, a, b, up=u, **fit_kw).transform
        if "R" not in R0:
            R0["R"] = T.R.copy()
        return np.concatenate([T.t, _rotvec(T.R @ R0["R"].T), [T.scale]]), T

    xf = x[cols_fit]
    p0, T = pose(xf)  # the solution; fixes R0, so the rotation vector is zero here
    tg = x[k_t: k_t + 3 * m].reshape(m, 3)
    value = np.concatenate([T.apply(tg).reshape(-1), p0[:6]])
    if not inp.sens:
        out = Linear(value)
    else:
        # The targets enter linearly (y = s R tg + t): only the fit is differenced; with
        # R = Exp(w) R0 at w = 0, dy/dw = -[s R tg]x (docs/uncertainty.md).
        Jp = jacobian(lambda z: pose(z)[0], xf)  # (7, fit inputs)
        J = np.zeros((3 * m + 6, len(x)))
        sR = T.scale * T.R
        for i in range(m):
            q = sR @ tg[i]
            skew = np.array([[0.0, -q[2], q[1]], [q[2], 0.0, -q[0]], [-q[1], q[0], 0.0]])
            J[3 * i: 3 * i + 3, cols_fit] = Jp[0:3] - skew @ Jp[3:6] + np.outer(T.R @ tg[i], Jp[6])
            J[3 * i: 3 * i + 3, k_t + 3 * i: k_t + 3 * i + 3] = sR
        J[3 * m:, cols_fit] = Jp[:6]
        out = Linear(value, {key: J @ mm for key, mm in inp.sens.items()})
    k = 3 * m
    return split(out.part(range(k))), out.part(range(k, k + 6))


def pose_covariance(pose: Linear) -> np.ndarray:
    """(6, 6) covariance of a fitted pose (tx, ty, tz in mm; wx, wy, wz in rad)."""
    return pose.cov()


# --------------------------------------------------------------------------- whole chains

def measured_rounds(model, rounds: Sequence[Mapping[str, Sequence[float]]], names: Sequence[str],
                    prefix: str) -> list[dict[str, Linear]]:
    """Shots of each round as Linear quantities, one source per shot ``prefix/r{k}/{name}``."""
    out = []
    for k, r in enumerate(rounds, start=1):
        out.append({nm: shot(model, r[nm], f"{prefix}/r{k}/{nm}") for nm in names})
    return out


def field_points(points: Mapping[str, Sequence[float]], names: Sequence[str], cov, source: str) -> dict[str, Linear]:
    """Points of a published field with its (3n, 3n) covariance over ``names`` (in that order)."""
    names = list(names)
    val = np.concatenate([np.asarray(points[n], dtype=float) for n in names])
    q = from_covariance(val, cov, source)
    return dict(zip(names, split(q)))


def level_frame_field(up: Linear, rounds: Sequence[Mapping[str, Linear]], tb1: str, tb2: str,
                      names: Sequence[str], origin) -> dict[str, Linear]:
    """External field (and method 2): per round the level frame, then the mean of rounds."""
    per_round = [level_frame_points(up, r[tb1], r[tb2], [r[n] for n in names], origin) for r in rounds]
    return dict(zip(names, split(mean([stack(pts) for pts in per_round]))))


def fitted_field(rounds: Sequence[Mapping[str, Linear]], nominal: Mapping[str, Linear], fit_names: Sequence[str],
                 names: Sequence[str], up: Linear | None = None, **fit_kw) -> tuple[dict[str, Linear], list[Linear]]:
    """Method 1 (and a consistency station): per round a best fit on ``fit_names`` of the
    field ``nominal``, the targets ``names`` transformed, then the mean. Returns (points, poses)."""
    per_round, poses = [], []
    for r in rounds:
        pts, pose = fitted_points([r[n] for n in fit_names], [nominal[n] for n in fit_names],
                                  [r[n] for n in names], fit_names, up=up, **fit_kw)
        per_round.append(stack(pts))
        poses.append(pose)
    return dict(zip(names, split(mean(per_round)))), poses


def two_station_field(up_b: Linear, rounds_a: Sequence[Mapping[str, Linear]], rounds_b: Sequence[Mapping[str, Linear]],
                      common: Sequence[str], tb1: str, tb2: str, names: Sequence[str], origin,
                      **fit_kw) -> dict[str, Linear]:
    """Method 3: per round A located in B on ``common``, TB1 carried into B, the level frame at
    B from up_b, TB1 (carried) and TB2, the points ``names`` of B transformed; then the mean."""
    per_round = []
    for ra, rb in zip(rounds_a, rounds_b):
        (tb1_b,), _ = fitted_points([ra[n] for n in common], [rb[n] for n in common], [ra[tb1]], common, **fit_kw)
        per_round.append(stack(level_frame_points(up_b, tb1_b, rb[tb2], [rb[n] for n in names], origin)))
    return dict(zip(names, split(mean(per_round))))


def joint_covariance(points: Mapping[str, Linear], names: Sequence[str] | None = None) -> np.ndarray:
    """(3n, 3n) covariance of a field's points over ``names`` (default: all, in order)."""
    names = list(points) if names is None else list(names)
    return stack([points[n] for n in names]).cov()
