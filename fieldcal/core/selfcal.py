"""Self-calibration of multilateration stations from their mutual distances (docs/methods.md §8).

n >= 4 stations measure the distances between each other (repeats allowed, each with its
own standard uncertainty). The station coordinates follow in the 3-2-1 datum: M1 at the
origin, M2 on +x, M3 in the xy plane with y > 0, M4 with z > 0 (paper sec. 2.2, eq. 3).

- n = 4, one distance per pair: the closed form of docs/methods.md §8 (paper eq. 4), vectorised so
  that Monte Carlo can run millions of calibrations at once.
- n > 4 or repeated distances: weighted least squares (Gauss-Newton) started from the closed
  form on M1..M4, further stations placed by multilateration (paper eq. 1).

The covariance of the result is the rigorous first-order one, ``(A^T W A)^-1`` in the 3-2-1
datum, which equals ``J Sigma_d J^T`` through the closed form for n = 4. The free-network
(inner-constraint, minimum-trace) covariance is the pseudo-inverse of the full normal matrix.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from fieldcal.core.multilateration import locate
from fieldcal.core.selfcal_lsq import (  # re-exported for callers of selfcal
    DATUM_FIXED,
    batch_least_squares,
    design_matrix,
    free_index,
    gauss_newton,
    inner_constraint_basis,
    to_inner_constraint,
)
from fieldcal.errors import GeometryError, InputError

__all__ = [
    "DATUM_FIXED", "PAIRS_4", "UNKNOWNS_4", "UNKNOWN_INDEX_4", "DistanceObservations", "SelfCalResult",
    "batch_least_squares", "calibrate", "calibrate_records", "check_closed_form", "closed_form_4",
    "closed_form_jacobian", "datum_321", "design_matrix", "free_index", "gauss_newton",
    "inner_constraint_basis", "natural_key", "observations", "residual_covariance", "to_inner_constraint",
    "unknowns_to_coordinates",
]

# Distance order of the closed form: d21, d31, d32, d41, d42, d43 (0-based station pairs).
PAIRS_4 = ((1, 0), (2, 0), (2, 1), (3, 0), (3, 1), (3, 2))
# The six unknowns of the 4-station datum, in the paper's order (eq. 4).
UNKNOWNS_4 = ("x2", "x3", "y3", "x4", "y4", "z4")
# Flat indices (3 * station + axis) of the unknowns, and of the coordinates fixed by the datum.
UNKNOWN_INDEX_4 = (3, 6, 7, 9, 10, 11)
# trials per column block of the vectorised closed form: rows of 128 KB, few enough blocks that
# the Python overhead per block stays small against the arithmetic (docs/performance.md)
CLOSED_FORM_BLOCK = 16_384
# A radicand counts as "noise" when it is within this many standard deviations of zero.
NOISE_K = 3.0


def natural_key(name: str):
    """Sort key so that M2 < M10 (station names are numbered, not alphabetic)."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


@dataclass(frozen=True)
class DistanceObservations:
    """Measured station-to-station distances.

    names   : station names; the order is the datum order (names[0] is M1, ...)
    i, j    : (m,) int, the two stations of each distance (i != j)
    d       : (m,) float, mm
    sigma   : (m,) float, mm, standard uncertainty of each distance
    where   : (m,) str, where each distance came from (``file:line``), may be empty
    """

    names: tuple[str, ...]
    i: np.ndarray
    j: np.ndarray
    d: np.ndarray
    sigma: np.ndarray
    where: tuple[str, ...]

    @property
    def n_stations(self) -> int:
        return len(self.names)

    def pair_label(self, k: int) -> str:
        a, b = sorted((int(self.i[k]), int(self.j[k])))
        return f"{self.names[a]}-{self.names[b]}"

    def pair_means(self) -> dict[tuple[int, int], tuple[float, float]]:
        """Weighted mean distance and its sigma per unordered pair (a < b)."""
        acc: dict[tuple[int, int], list[float]] = {}
        for a, b, d, s in zip(self.i, self.j, self.d, self.sigma):
            key = (min(a, b), max(a, b))
            w = 1.0 / s**2
            sw = acc.setdefault(key, [0.0, 0.0])
            sw[0] += w * d
            sw[1] += w
        return {k: (v[0] / v[1], 1.0 / np.sqrt(v[1])) for k, v in acc.items()}


def observations(records, *, sigma_default: float | None = None, order=None) -> DistanceObservations:
    """Build observations from ``(from, to, distance_mm, sigma_mm_or_None[, where])`` records.

    order : station names in datum order; default the natural sort of the names (M1, M2, ...).
    """
    rows = [tuple(r) + ("",) * (5 - len(r)) for r in records]
    if not rows:
        raise InputError("no distances given")
    seen: set[str] = set()
    for a, b, d, s, where in rows:
        a, b = str(a).strip(), str(b).strip()
        if not a or not b:
            raise InputError("a distance without a station name", context=where)
        if a == b:
            raise InputError(f"distance from station {a} to itself", context=where)
        if not np.isfinite(d) or d <= 0:
            raise InputError(f"distance {a}-{b} must be a positive number of mm, got {d}", context=where)
        if s is None or (isinstance(s, float) and np.isnan(s)):
            if sigma_default is None:
                raise InputError(f"no sigma for distance {a}-{b}", context=where,
                                 hint="add a sigma column or give --sigma-d")
        elif not np.isfinite(s) or s <= 0:
            raise InputError(f"sigma of distance {a}-{b} must be positive, got {s}", context=where)
        seen.update((a, b))
    if order is None:
        names = tuple(sorted(seen, key=natural_key))
    else:
        names = tuple(order)
        missing = seen - set(names)
        if missing:
            raise InputError(f"stations not in the given order: {', '.join(sorted(missing))}")
    index = {n: k for k, n in enumerate(names)}
    i = np.array([index[str(r[0]).strip()] for r in rows])
    j = np.array([index[str(r[1]).strip()] for r in rows])
    d = np.array([float(r[2]) for r in rows])
    sigma = np.array([float(sigma_default) if (r[3] is None or np.isnan(r[3])) else float(r[3])
                      for r in rows])
    return DistanceObservations(names, i, j, d, sigma, tuple(str(r[4]) for r in rows))


# --------------------------------------------------------------------------- closed form


def closed_form_4(d: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The 4-station closed form, vectorised (docs/methods.md §8, paper eq. 4).

    d : (6, ...) float, mm, in the order d21, d31, d32, d41, d42, d43
    out : optional C-contiguous (6, N) float array for the result when d is (6, N) (a Monte
          Carlo reuses one per chunk, docs/performance.md)
    Returns (6, ...) the unknowns x2, x3, y3, x4, y4, z4 (NaN where a root is negative).

    Written with in-place ufuncs on column blocks and a few scratch rows: no temporary per
    operation (at 16,384 trials per chunk allocating them cost five times the arithmetic).
    Each value is computed by the same operations in the same order as the textbook form
    x3 = (d21^2 + d31^2 - d32^2) * (0.5 / x2), ..., so the results are bit for bit the same.
    """
    d = np.asarray(d, dtype=float)
    rows = d.reshape(6, -1)
    n = rows.shape[1]
    res = np.empty((6, n)) if out is None else out
    b = max(1, min(CLOSED_FORM_BLOCK, n))
    scratch = np.empty((5, b))
    mul, add, sub, div, sqrt = np.multiply, np.add, np.subtract, np.divide, np.sqrt
    with np.errstate(invalid="ignore", divide="ignore"):
        for a in range(0, n, b):
            e = min(a + b, n)
            s21, s31, s41, t, u = scratch[:, :e - a]
            d21, d31, d32, d41, d42, d43 = rows[:, a:e]
            x2, x3, y3, x4, y4, z4 = res[:, a:e]
            mul(d21, d21, out=s21)
            mul(d31, d31, out=s31)
            mul(d41, d41, out=s41)
            x2[...] = d21
            div(0.5, d21, out=z4)                               # 1 / (2 x2), z4 as scratch
            add(s21, s31, out=t)                                # x3 = (s21 + s31 - d32^2) / (2 x2)
            mul(d32, d32, out=u)                                # (= (d32^2 - d31^2 - x2^2) / (-2 x2))
            sub(t, u, out=t)
            mul(t, z4, out=x3)
            add(s21, s41, out=t)                                # x4 = (s21 + s41 - d42^2) / (2 x2)
            mul(d42, d42, out=u)
            sub(t, u, out=t)
            mul(t, z4, out=x4)
            mul(x3, x3, out=t)                                  # y3 = sqrt(s31 - x3^2)
            sub(s31, t, out=t)
            sqrt(t, out=y3)
            add(s41, s31, out=t)                                # y4 = (s41 + s31 - d43^2 - 2 x3 x4) / (2 y3)
            mul(d43, d43, out=u)
            sub(t, u, out=t)
            mul(x3, 2.0, out=u)
            mul(u, x4, out=u)
            sub(t, u, out=t)
            mul(y3, 2.0, out=u)
            div(t, u, out=y4)
            mul(x4, x4, out=t)                                  # z4 = sqrt(s41 - x4^2 - y4^2)
            sub(s41, t, out=t)
            mul(y4, y4, out=u)
            sub(t, u, out=t)
            sqrt(t, out=z4)
    return res if out is not None else res.reshape(d.shape)


def closed_form_jacobian(d: np.ndarray) -> np.ndarray:
    """Full Jacobian d(x2, x3, y3, x4, y4, z4) / d(d21, d31, d32, d41, d42, d43), (6, 6).

    Chain rule through eq. 4 keeping every dependence (the rigorous propagation): each
    intermediate unknown is a function of the distances, not an independent input.
    """
    d = np.asarray(d, dtype=float)
    x2, x3, y3, x4, y4, z4 = closed_form_4(d)
    d21, d31, d32, d41, d42, d43 = d
    e = np.eye(6)
    g_x2 = e[0]
    g_x3 = (d31 * e[1] - d32 * e[2]) / x2 + (0.5 + (d32**2 - d31**2) / (2 * x2**2)) * g_x2
    g_y3 = (d31 * e[1] - x3 * g_x3) / y3
    g_x4 = (d41 * e[3] - d42 * e[4]) / x2 + (0.5 + (d42**2 - d41**2) / (2 * x2**2)) * g_x2
    g_y4 = (d41 * e[3] + d31 * e[1] - d43 * e[5] - x4 * g_x3 - x3 * g_x4) / y3 - y4 / y3 * g_y3
    g_z4 = (d41 * e[3] - x4 * g_x4 - y4 * g_y4) / z4
    return np.stack((g_x2, g_x3, g_y3, g_x4, g_y4, g_z4))


def check_closed_form(d: np.ndarray, sigma: np.ndarray, names) -> np.ndarray:
    """Solve one 4-station closed form, raising GeometryError for unsolvable geometry.

    A negative radicand beyond noise means the distances are inconsistent (triangle or
    tetrahedron inequality violated); a radicand within noise of zero means M1, M2, M3 are
    collinear or M1..M4 coplanar, which the datum cannot handle.
    """
    d = np.asarray(d, dtype=float)
    sig = float(np.max(sigma))
    m1, m2, m3, m4 = names[:4]
    x2 = d[0]
    x3 = (d[0] ** 2 + d[1] ** 2 - d[2] ** 2) / (2 * x2)
    r3 = d[1] ** 2 - x3**2
    noise3 = NOISE_K * 2.0 * sig * max(d[0], d[1], d[2]) * 2.0   # sigma of the radicand, mm^2
    if r3 < -noise3:
        raise GeometryError(
            f"distances {m1}-{m2}, {m1}-{m3}, {m2}-{m3} violate the triangle inequality "
            f"(height of {m3} squared = {r3:.6g} mm^2)", hint="check these three distances")
    if r3 <= noise3:
        raise GeometryError(
            f"stations {m1}, {m2}, {m3} are collinear within the noise (height of {m3} above "
            f"{m1}-{m2}: {np.sqrt(max(r3, 0.0)):.4g} mm)",
            hint="the 3-2-1 datum needs M3 off the line M1-M2; renumber the stations or move one")
    y3 = np.sqrt(r3)
    x4 = (d[0] ** 2 + d[3] ** 2 - d[4] ** 2) / (2 * x2)
    y4 = (d[3] ** 2 + d[1] ** 2 - d[5] ** 2 - 2 * x3 * x4) / (2 * y3)
    r4 = d[3] ** 2 - x4**2 - y4**2
    scale = float(np.max(d))
    noise4 = NOISE_K * 2.0 * sig * scale * (2.0 + scale / y3)
    if r4 < -noise4:
        raise GeometryError(
            f"distances among {m1}, {m2}, {m3}, {m4} are inconsistent: no real position of {m4} "
            f"(z4 squared = {r4:.6g} mm^2)", hint="check the distances to " + m4)
    if r4 <= noise4:
        raise GeometryError(
            f"stations {m1}, {m2}, {m3}, {m4} are coplanar within the noise (height of {m4}: "
            f"{np.sqrt(max(r4, 0.0)):.4g} mm)",
            hint="self-calibration needs the stations to span 3-D; raise or lower one station")
    return closed_form_4(d)


def unknowns_to_coordinates(u: np.ndarray) -> np.ndarray:
    """(6,) x2, x3, y3, x4, y4, z4 -> (4, 3) station coordinates in the 3-2-1 datum."""
    x = np.zeros(12)
    x[list(UNKNOWN_INDEX_4)] = u
    return x.reshape(4, 3)


def datum_321(points: np.ndarray) -> tuple[np.ndarray, bool]:
    """Express station coordinates (n, 3) in the 3-2-1 datum of their first four stations.

    Returns (coordinates (n, 3), mirrored): ``mirrored`` is True when M4 fell below the plane
    and z was flipped (distances cannot tell a layout from its mirror image).
    """
    p = np.asarray(points, dtype=float)
    ex = p[1] - p[0]
    if np.linalg.norm(ex) == 0:
        raise GeometryError("stations M1 and M2 coincide")
    ex = ex / np.linalg.norm(ex)
    v = p[2] - p[0]
    ey = v - (v @ ex) * ex
    if np.linalg.norm(ey) < 1e-9 * max(np.linalg.norm(v), 1.0):
        raise GeometryError("stations M1, M2, M3 are collinear")
    ey = ey / np.linalg.norm(ey)
    ez = np.cross(ex, ey)
    out = (p - p[0]) @ np.stack((ex, ey, ez)).T
    mirrored = bool(len(p) > 3 and out[3, 2] < 0)
    if mirrored:
        out[:, 2] *= -1
    return out, mirrored


# --------------------------------------------------------------------------- start values


def _start(obs: DistanceObservations) -> np.ndarray:
    """Closed form on M1..M4 (weighted pair means), then place the rest by multilateration."""

    n, names = obs.n_stations, obs.names
    if n < 4:
        raise GeometryError(f"self-calibration needs at least 4 stations, got {n} ({', '.join(names)})")
    means = obs.pair_means()
    d4, s4, missing = [], [], []
    for a, b in PAIRS_4:
        key = (b, a)
        if key not in means:
            missing.append(f"{names[b]}-{names[a]}")
        else:
            d4.append(means[key][0])
            s4.append(means[key][1])
    if missing:
        alt = _start_elsewhere(obs) if n > 4 else None
        if alt is not None:
            return alt
        raise GeometryError("the start needs four stations with all six mutual distances: among "
                            f"{', '.join(names[:4])} missing {', '.join(missing)}, and no other four stations "
                            "give a placeable network", hint="measure the missing pairs")
    x = np.full((n, 3), np.nan)
    x[:4] = unknowns_to_coordinates(check_closed_form(np.array(d4), np.array(s4), names))
    placed = set(range(4))
    while len(placed) < n:
        best, links = None, []
        for k in range(n):
            if k in placed:
                continue
            lk = [(o, means[(min(k, o), max(k, o))]) for o in placed if (min(k, o), max(k, o)) in means]
            if best is None or len(lk) > len(links):
                best, links = k, lk
        if len(links) < 4:
            left = sorted(set(range(n)) - placed)
            raise GeometryError(
                "cannot place station(s) " + ", ".join(names[k] for k in left) + ": each needs "
                "distances to at least 4 already placed stations (has "
                f"{len(links)} for {names[best]})", hint="measure more pairs to these stations")
        st = np.array([x[o] for o, _ in links])
        dd = np.array([m[0] for _, m in links])
        ss = np.array([m[1] for _, m in links])
        try:
            x[best] = locate(st, dd, ss).position
        except GeometryError as exc:
            raise GeometryError(f"cannot place station {names[best]}: {exc.message}",
                                hint=exc.hint) from None
        placed.add(best)
    return x


def _start_elsewhere(obs: DistanceObservations):
    """Start from another complete set of four stations, then move the result into the
    3-2-1 datum of M1..M4 (a network can be solvable without the M1..M4 pairs all measured)."""

    n = obs.n_stations
    means = obs.pair_means()
    for quad in combinations(range(n), 4):
        if not all((min(a, b), max(a, b)) in means for a, b in combinations(quad, 2)):
            continue
        order = list(quad) + [k for k in range(n) if k not in quad]
        inv = np.empty(n, dtype=int)
        inv[order] = np.arange(n)
        perm = DistanceObservations(tuple(obs.names[k] for k in order), inv[obs.i], inv[obs.j], obs.d,
                                    obs.sigma, obs.where)
        try:
            x_perm = _start(perm)
            x, _ = datum_321(x_perm[inv])
        except GeometryError:
            continue
        return x
    return None


# --------------------------------------------------------------------------- result


# With as many distances as unknowns (4 stations, 6 distances) the residuals are zero whatever
# the distances: the acceptance test cannot fail, and is reported as a warning.
NO_REDUNDANCY = "no redundancy: the residuals cannot test the distances"


@dataclass(frozen=True)
class SelfCalResult:
    """Station coordinates in the 3-2-1 datum with their rigorous covariance.

    names        : station names, datum order
    coordinates  : (n, 3) mm
    covariance   : (3n, 3n) mm^2, a-priori, first order (zeros for the datum-fixed coordinates)
    residuals    : (m,) mm, computed minus observed distance, in observation order
    method       : 'closed-form' or 'least-squares'
    dof          : redundancy m - (3n - 6)
    s0           : a-posteriori standard deviation of unit weight (NaN when dof = 0)
    iterations   : Gauss-Newton iterations (0 for the closed form)
    free_coordinates : (n, 3) mm, free-network solution (rigid fit on the reference / centroid)
    free_covariance  : (3n, 3n) mm^2, inner-constraint (minimum-trace) covariance
    """

    names: tuple[str, ...]
    coordinates: np.ndarray
    covariance: np.ndarray
    residuals: np.ndarray
    observations: DistanceObservations
    method: str
    dof: int
    s0: float
    iterations: int
    free_coordinates: np.ndarray
    free_covariance: np.ndarray

    @property
    def sigma(self) -> np.ndarray:
        """(n, 3) mm, per-coordinate standard uncertainty in the 3-2-1 datum."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0, None)).reshape(-1, 3)

    @property
    def variance_sum(self) -> float:
        """sigma_m^2 = sum of all coordinate variances, mm^2 (paper eq. 8)."""
        return float(np.trace(self.covariance))

    @property
    def inner_trace(self) -> float:
        """Trace of the minimum-trace (inner-constraint) covariance, mm^2 (docs/methods.md §8)."""
        return float(np.trace(self.free_covariance))


def _rigid_fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """src (n, 3) moved onto dst by the orthogonal motion that fits best (Kabsch, no scale).

    Distances cannot tell a network from its mirror image, so a reflection is allowed here:
    the reference decides the handedness of the free-network solution.
    """
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    h = (src - cs).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    r = vt.T @ u.T
    return (src - cs) @ r.T + cd


def calibrate(obs: DistanceObservations, *, reference: np.ndarray | None = None) -> SelfCalResult:
    """Self-calibrate the stations from their mutual distances (docs/methods.md §8).

    obs       : the distances; names[0..3] define the datum (M1..M4)
    reference : optional (n, 3) mm approximate/design coordinates for the free-network solution
                (rigid best fit onto them); default the datum solution moved to its centroid.
    Raises GeometryError for geometry that cannot be solved, naming the stations.
    """
    n = obs.n_stations
    x0 = _start(obs)   # names missing pairs and unplaceable stations (needs >= 3n - 6 pairs)
    free = free_index(n)
    if n == 4 and len(obs.d) == 6:
        x, iterations, method = x0, 0, "closed-form"
        dist, a = design_matrix(x, obs.i, obs.j)
        af = a[:, free]
        normal = af.T @ (af / obs.sigma[:, None] ** 2)
    else:
        x, normal, iterations = gauss_newton(x0, obs)
        method = "least-squares" if n > 4 else "least-squares (repeated distances)"
        dist, a = design_matrix(x, obs.i, obs.j)
    if x[3, 2] <= 0:
        raise GeometryError(f"station {obs.names[3]} ended on the wrong side of the datum plane")
    cov_free = np.linalg.inv(normal)
    cov = np.zeros((3 * n, 3 * n))
    cov[np.ix_(free, free)] = cov_free
    resid = dist - obs.d
    dof = len(obs.d) - (3 * n - 6)
    w = 1.0 / obs.sigma**2
    s0 = float(np.sqrt(np.sum(w * resid**2) / dof)) if dof > 0 else float("nan")
    if reference is None:
        xf = x - x.mean(axis=0)
    else:
        xf = _rigid_fit(x, np.asarray(reference, dtype=float))
    _, a_full = design_matrix(xf, obs.i, obs.j)
    cov_inner = np.linalg.pinv(a_full.T @ (w[:, None] * a_full), rcond=1e-12, hermitian=True)
    return SelfCalResult(obs.names, x, cov, resid, obs, method, dof, s0, iterations, xf, cov_inner)


def residual_covariance(res: SelfCalResult) -> np.ndarray:
    """(m, m) mm^2: the covariance of the distance residuals of an honest table, first order:
    ``Sigma - A (A^T W A)^-1 A^T`` (A the design matrix at the solution, W = Sigma^-1). Zero
    without redundancy."""
    _, a = design_matrix(res.coordinates, res.observations.i, res.observations.j)
    return np.diag(res.observations.sigma ** 2) - a @ res.covariance @ a.T


def calibrate_records(records, *, sigma_default: float | None = None) -> SelfCalResult:
    """Convenience for the procedure engine: records ``(from, to, d_mm, sigma_mm)`` -> result."""
    return calibrate(observations(records, sigma_default=sigma_default))
