"""Library entry for ``fieldcal layout optimize``: station positions optimised against a
criterion (docs/methods.md §8). Its own module because the optimiser loads scipy.optimize,
which the other multilateration commands (fieldcal/app/multilat.py) do not need.
Lengths in mm, variances in mm^2.
"""

from __future__ import annotations

from dataclasses import dataclass

from fieldcal.app.multilat import check_positive
from fieldcal.core.layout_optimize import CRITERIA
from fieldcal.core.layout_optimize import optimize_layout as optimize
from fieldcal.core.selfcal_run import rng_of
from fieldcal.errors import InputError
from fieldcal.io.distances import parse_box


@dataclass(frozen=True)
class LayoutOptimum:
    result: object        # layout_optimize result
    names: list
    bounds: list
    volume: list | None
    seed: int


def optimize_layout(criterion: str, *, volume: str | None, bounds: str, min_spacing: float, stations: int,
                    sigma_d: float, starts: int, seed: int | None) -> LayoutOptimum:
    """``fieldcal layout optimize``: station positions optimised against ``criterion``."""
    if criterion not in CRITERIA:
        raise InputError(f"--criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}",
                         context="--criterion")
    check_positive(sigma_d, "--sigma-d")
    if min_spacing < 0 or starts < 1 or stations < 4:
        raise InputError("need --min-spacing >= 0, --starts >= 1 and --stations >= 4")
    box = parse_box(bounds, "--bounds")
    vol = parse_box(volume, "--volume") if volume else None
    rng, seed = rng_of(seed)
    res = optimize(criterion, n_stations=stations, bounds=box, volume=vol,
                   min_spacing=min_spacing, sigma_d=sigma_d, starts=starts, rng=rng)
    return LayoutOptimum(res, [f"M{k + 1}" for k in range(stations)], box, vol, seed)
