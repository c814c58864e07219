"""Library entry for multilateration: self-calibration of the stations from their mutual
distances, locating targets from known stations, and the layout studies (docs/methods.md §8;
the layout optimiser is fieldcal/app/layout.py).

The commands (fieldcal/cli/multilat.py) call these functions; they only parse options and
render. The self-calibration itself, which the ``selfcal`` recipe step shares, is
fieldcal/core/selfcal_run.py.
Lengths in mm, variances in mm^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fieldcal import __version__
from fieldcal.core import layout as lay
from fieldcal.core import propagation as pr
from fieldcal.core.multilateration import locate
from fieldcal.core.selfcal_run import SelfCalRun, check_propagation, rng_of, self_calibrate
from fieldcal.errors import GeometryError, InputError
from fieldcal.io.distances import read_distances, read_stations, read_target_distances


def software() -> str:
    return f"fieldcal {__version__}"


def check_positive(value: float, flag: str) -> None:
    if not (value > 0 and math.isfinite(value)):
        raise InputError(f"{flag} must be a positive number of mm, got {value}", context=flag)


def selfcal_file(path, *, sigma_d: float, propagation: str = "both", mc: int = 0,
                 seed: int | None = None, mc_workers: int = 1) -> SelfCalRun:
    """``fieldcal selfcal``: the distance table at ``path`` self-calibrated."""

    check_propagation(propagation)
    check_positive(sigma_d, "--sigma-d")
    if mc < 0:
        raise InputError("--mc must be >= 0", context="--mc")
    records = read_distances(str(path))
    run = self_calibrate(records, sigma_d=sigma_d, propagation=propagation, mc=mc, seed=seed, context=str(path),
                         mc_workers=mc_workers)
    return replace(run, software=software())


def parse_side(text: str) -> list[float]:
    """``--side``: +x, -x, +y, -y, +z, -z or a direction x,y,z."""
    axes = {"x": 0, "y": 1, "z": 2}
    t = text.strip().lower()
    if len(t) == 2 and t[0] in "+-" and t[1] in axes:
        v = [0.0, 0.0, 0.0]
        v[axes[t[1]]] = 1.0 if t[0] == "+" else -1.0
        return v
    try:
        v = [float(p) for p in t.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not any(v):
        raise InputError(f"--side must be +x, -x, +y, -y, +z, -z or a direction x,y,z; got {text!r}",
                         context="--side")
    return v


def multilaterate_files(stations, distances, *, sigma_d: float, side: str) -> tuple[dict, str]:
    """``fieldcal multilaterate``: every target of the distance table located (paper eq. 1).

    Returns ({target: position, sigma, covariance ...}, what the covariance comes from)."""

    check_positive(sigma_d, "--sigma-d")
    side_v = parse_side(side)
    sf = read_stations(str(stations))
    index = {nm: k for k, nm in enumerate(sf.names)}
    coords = np.array(sf.coordinates, dtype=float)
    cov = None if sf.covariance is None else np.array(sf.covariance, dtype=float)
    rows = read_target_distances(str(distances))
    targets: dict[str, list] = {}
    for tgt, st, d, s, where in rows:
        if st not in index:
            raise InputError(f"station {st!r} is not in {stations}", context=where)
        if d <= 0:
            raise InputError(f"distance must be positive, got {d}", context=where)
        if s is not None and s <= 0:
            raise InputError(f"sigma must be positive, got {s}", context=where)
        targets.setdefault(tgt, []).append((index[st], d, sigma_d if s is None else s, where))
    out = {}
    for tgt, obs in targets.items():
        k = np.array([o[0] for o in obs])
        flat = np.concatenate([np.arange(3 * i, 3 * i + 3) for i in k])
        try:
            fix = locate(coords[k], np.array([o[1] for o in obs]), np.array([o[2] for o in obs]),
                         station_covariance=None if cov is None else cov[np.ix_(flat, flat)], side=side_v)
        except GeometryError as exc:
            raise GeometryError(f"target {tgt}: {exc.message}", context=obs[0][3], hint=exc.hint) from None
        out[tgt] = {
            "position": fix.position, "sigma": fix.sigma, "covariance_mm2": fix.covariance,
            "sigma_distances": np.sqrt(np.diag(fix.covariance_distances)),
            "sigma_stations": np.sqrt(np.diag(fix.covariance_stations)),
            "residuals": {sf.names[o[0]]: float(r) for o, r in zip(obs, fix.residuals)},
            "dof": fix.dof, "s0": fix.s0, "mirror_resolved_by_side": side if fix.mirror else None,
        }
    note = "distances and stations" if cov is not None else "distances only (no station covariance given)"
    return out, note


def load_layouts(names, x2=None, y3=None, z4=None, edge=None) -> list:
    """Standard layouts by name (sized by x2, y3, z4 or edge, mm) or station files."""

    names = list(names) or ["tri-rectangular", "regular-tetrahedron"]
    tri_from = None
    if x2 is None and y3 is None and z4 is None and "general" in names and "regular-tetrahedron" not in names:
        tri_from = lay.general().datum          # paper table 3: layout 1 sized like layout 3
    out = []
    for nm in names:
        if nm in lay.STANDARD:
            if nm == "tri-rectangular" and tri_from is not None:
                out.append(lay.tri_rectangular(tri_from[1, 0], tri_from[2, 1], tri_from[3, 2]))
            else:
                out.append(lay.standard_layout(nm, x2=x2, y3=y3, z4=z4, edge=edge))
            continue
        if not Path(nm).exists():
            raise InputError(f"unknown layout {nm!r}: not a standard layout and no such file",
                             context="--layout", hint="use " + ", ".join(lay.STANDARD) + " or a YAML file")
        sf = read_stations(nm)
        if len(sf.names) < 4:
            raise InputError(f"a layout needs at least 4 stations, found {len(sf.names)}", context=nm)
        out.append(lay.Layout(Path(sf.title).stem if sf.title == nm else sf.title, tuple(sf.names),
                              np.array(sf.coordinates, dtype=float)))
    return out


@dataclass(frozen=True)
class LayoutComparison:
    studies: list
    verdicts: list
    notes: list
    seed: int


def compare_layouts(names, *, x2=None, y3=None, z4=None, edge=None, sigma_d: float = 0.01,
                    experiments: int = 3, calibrations: int = 10, mc: int = 200_000,
                    seed: int | None = None) -> LayoutComparison:
    """``fieldcal layout compare``: the paper's layout simulation (tables 2, 3) per layout."""
    check_positive(sigma_d, "--sigma-d")
    for flag, v in (("--x2", x2), ("--y3", y3), ("--z4", z4), ("--edge", edge)):
        if v is not None:
            check_positive(v, flag)
    if experiments < 1 or calibrations < 2 or mc < 0:
        raise InputError("need --experiments >= 1, --calibrations >= 2 and --mc >= 0")
    layouts = load_layouts(names or [], x2, y3, z4, edge)
    rng, seed = rng_of(seed)
    studies, verdicts = lay.compare(layouts, sigma_d, experiments=experiments,
                                    calibrations=calibrations, mc_n=mc, rng=rng)
    notes = []
    if any(s.layout.name == "general" for s in studies):
        notes.append("general layout: y4 = 5500 mm, as the paper's table 3 values imply (its table 1 prints 550)")
    if len({len(s.layout.names) for s in studies}) > 1:
        notes.append("the layouts have different numbers of stations: their variance sums add up "
                     "different numbers of unknowns; the inner-constraint trace compares them better")
    for s in studies:
        if "sequential" in s.summaries:
            for w in pr.disagreements(s.summaries["sequential"], s.summaries["rigorous"], s.layout.names):
                notes.append(f"{s.layout.name}: {w}")
    return LayoutComparison(studies, verdicts, notes, seed)
