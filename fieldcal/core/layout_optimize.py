"""Numerical optimisation of a station layout (the question the paper leaves open, sec. 3).

Criteria (smaller is better, all at a given sigma_d):
- ``variance-sum``: sigma_m^2 of the rigorous 3-2-1 datum covariance (paper eq. 8);
- ``inner-trace``: trace of the inner-constraint (minimum-trace) covariance (docs/methods.md §8);
- ``volume``: the mean 3-D standard uncertainty sqrt(trace cov_T) of targets on a grid over
  a measurement volume, each target multilaterated by all stations (paper eq. 1), counting
  the stations' own calibration covariance (inner-constraint datum).

Stations are kept in a box (``bounds``) and at least ``min_spacing`` apart; several starts
(the paper's layouts fitted into the box, then random ones) run SLSQP in box-normalised
variables.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from fieldcal.core import layout as lay
from fieldcal.core import multilateration as ml
from fieldcal.core import selfcal as sc
from fieldcal.errors import GeometryError, InputError

CRITERIA = ("variance-sum", "inner-trace", "volume")
DEGENERATE = 1e12


def _pairs(n: int):
    return np.array([(a, b) for b in range(n) for a in range(b + 1, n)]).T


def _normal(x: np.ndarray, sigma_d: float) -> np.ndarray:
    i, j = _pairs(len(x))
    with np.errstate(invalid="ignore", divide="ignore"):  # coincident stations: NaN, caught by _eigh
        _, a = sc.design_matrix(x, i, j)
    return a.T @ a / sigma_d**2


def _eigh(m: np.ndarray, vectors: bool = False):
    """Eigen-decomposition of a normal matrix, or None when it is not finite or LAPACK does not
    converge (a degenerate start: coincident stations give NaN directions)."""
    if not np.all(np.isfinite(m)):
        return None
    try:
        return np.linalg.eigh(m) if vectors else np.linalg.eigvalsh(m)
    except np.linalg.LinAlgError:
        return None


def variance_sum(x: np.ndarray, sigma_d: float) -> float:
    """Rigorous sigma_m^2 (mm^2) of the stations x (n, 3) in their 3-2-1 datum (eq. 8)."""
    try:
        xd = sc.datum_321(x)[0]
    except GeometryError:
        return DEGENERATE
    f = sc.free_index(len(x))
    nm = _normal(xd, sigma_d)[np.ix_(f, f)]
    ev = _eigh(nm)
    if ev is None or not np.all(np.isfinite(ev)) or ev[0] <= 1e-12 * ev[-1]:
        return DEGENERATE
    return float(np.sum(1.0 / ev))


def inner_covariance(x: np.ndarray, sigma_d: float) -> np.ndarray | None:
    """Inner-constraint covariance (3n, 3n) = pseudo-inverse of the full normal matrix."""
    dec = _eigh(_normal(x, sigma_d), vectors=True)
    if dec is None:
        return None
    ev, v = dec
    keep = ev[6:]
    if not np.all(np.isfinite(ev)) or keep[0] <= 1e-12 * keep[-1]:
        return None
    vk = v[:, 6:]
    return (vk / keep) @ vk.T


def inner_trace(x: np.ndarray, sigma_d: float) -> float:
    """Trace of the minimum-trace covariance (mm^2): the sum of 1/lambda over non-null modes."""
    ev = _eigh(_normal(x, sigma_d))
    if ev is None:
        return DEGENERATE
    ev = ev[6:]
    if not np.all(np.isfinite(ev)) or ev[0] <= 1e-12 * ev[-1]:
        return DEGENERATE
    return float(np.sum(1.0 / ev))


def volume_grid(box, per_axis: int = 5) -> np.ndarray:
    """(per_axis^3, 3) target grid over box = (xmin, ymin, zmin, xmax, ymax, zmax) mm."""
    lo, hi = np.asarray(box[:3], float), np.asarray(box[3:], float)
    axes = [np.linspace(lo[k], hi[k], per_axis) for k in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def volume_uncertainty(x: np.ndarray, sigma_d: float, targets: np.ndarray) -> float:
    """Mean sqrt(trace cov_T) in mm over the targets, station covariance included."""
    cs = inner_covariance(x, sigma_d)
    if cs is None:
        return DEGENERATE
    diff = targets[:, None, :] - x[None]
    if np.min(np.linalg.norm(diff, axis=2)) < 1e-6:
        return DEGENERATE
    with np.errstate(all="ignore"):
        try:
            cov = ml.target_covariances(x, targets, sigma_d, cs)
        except np.linalg.LinAlgError:
            return DEGENERATE
    tr = np.trace(cov, axis1=1, axis2=2)
    if not np.all(np.isfinite(tr)) or np.any(tr <= 0):
        return DEGENERATE
    return float(np.mean(np.sqrt(tr)))


def criterion_value(criterion: str, x: np.ndarray, sigma_d: float, targets=None) -> float:
    if criterion == "variance-sum":
        return variance_sum(x, sigma_d)
    if criterion == "inner-trace":
        return inner_trace(x, sigma_d)
    if criterion == "volume":
        return volume_uncertainty(x, sigma_d, targets)
    raise InputError(f"unknown criterion '{criterion}'", hint="use " + ", ".join(CRITERIA))


@dataclass(frozen=True)
class OptimizeResult:
    """The best layout found.

    criterion   : the criterion name; value in mm^2 (variance-sum, inner-trace) or mm (volume)
    coordinates : (n, 3) mm, in the bounds box frame
    datum       : (n, 3) mm, the same layout in the 3-2-1 datum
    standard    : paper layout name -> its criterion value (as designed, 4 stations)
    start_values: best value reached from each start
    evaluations : criterion evaluations in total
    """

    criterion: str
    value: float
    coordinates: np.ndarray
    datum: np.ndarray
    min_spacing_mm: float
    standard: dict
    start_values: tuple
    evaluations: int
    unit: str


def _fit_into_box(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    c = x - x.min(axis=0)
    span = np.where(np.ptp(x, axis=0) > 0, np.ptp(x, axis=0), 1.0)
    s = np.min((hi - lo) / span)
    return lo + c * s + 0.5 * ((hi - lo) - span * s)


def optimize_layout(criterion: str, *, n_stations: int = 4, bounds=(0, 0, 0, 5000, 5000, 5000),
                    volume=None, min_spacing: float = 500.0, sigma_d: float = 0.01,
                    starts: int = 8, per_axis: int = 5, rng: np.random.Generator) -> OptimizeResult:
    """Optimise station positions against a criterion (scipy SLSQP, several starts)."""
    if criterion not in CRITERIA:
        raise InputError(f"unknown criterion '{criterion}'", hint="use " + ", ".join(CRITERIA))
    if n_stations < 4:
        raise InputError(f"self-calibration needs at least 4 stations, got {n_stations}")
    lo, hi = np.asarray(bounds[:3], float), np.asarray(bounds[3:], float)
    if np.any(hi <= lo):
        raise InputError("bounds need xmin < xmax, ymin < ymax, zmin < zmax")
    targets = None
    if criterion == "volume":
        if volume is None:
            raise InputError("the volume criterion needs --volume xmin,ymin,zmin,xmax,ymax,zmax")
        targets = volume_grid(volume, per_axis)
    span = hi - lo
    n = n_stations
    ia, ib = _pairs(n)
    count = [0]

    def to_x(v):
        return lo + v.reshape(n, 3) * span

    def f(v):
        count[0] += 1
        val = criterion_value(criterion, to_x(v), sigma_d, targets)
        return np.log(val)   # log: scale-free steps, the criterion spans decades

    def spacing(v):
        x = to_x(v)
        return (np.sum((x[ia] - x[ib]) ** 2, axis=1) - min_spacing**2) / float(span.max()) ** 2

    inits = []
    if n == 4:
        for name in lay.STANDARD:
            x = lay.standard_layout(name).datum
            inits.append((_fit_into_box(x, lo, hi) - lo) / span)
    while len(inits) < max(starts, 1):
        inits.append(rng.uniform(0.05, 0.95, size=(n, 3)))
    best, best_val, start_vals = None, np.inf, []
    for v0 in inits[:max(starts, 1)]:
        res = minimize(f, v0.reshape(-1), method="SLSQP", bounds=[(0.0, 1.0)] * (3 * n),
                       constraints=[{"type": "ineq", "fun": spacing}],
                       options={"maxiter": 300, "ftol": 1e-10})
        v = np.clip(res.x, 0, 1)
        ok = bool(np.all(np.isfinite(v))) and np.all(spacing(v) >= -1e-9)
        val = criterion_value(criterion, to_x(v), sigma_d, targets) if ok else DEGENERATE
        start_vals.append(float(val) if ok else float("inf"))
        if ok and val < best_val:
            best, best_val = v, val
    if best is None or best_val >= DEGENERATE:
        raise GeometryError("no start reached a valid layout",
                            hint="widen --bounds or lower --min-spacing")
    x = to_x(best)
    standard = {name: criterion_value(criterion, lay.standard_layout(name).datum, sigma_d, targets)
                for name in lay.STANDARD}
    unit = "mm" if criterion == "volume" else "mm^2"
    return OptimizeResult(criterion, float(best_val), x, sc.datum_321(x)[0], float(min_spacing),
                          standard, tuple(start_vals), count[0], unit)
