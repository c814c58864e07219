"""Multilateration commands: selfcal, layout compare/optimize, multilaterate (docs/methods.md §8).

The workflows are in fieldcal/app/multilat.py; a command parses its options, makes one library
call and renders. Only typer and the standard library at module level: numpy, rich and the
library are imported inside the commands so that ``fieldcal --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

layout_app = typer.Typer(name="layout", help="Compare and optimise station layouts for self-calibration.\n\n"
                         "Example: fieldcal layout compare --edge 5000 --json",
                         no_args_is_help=True, add_completion=False, rich_markup_mode=None)


# --------------------------------------------------------------------------- selfcal


def selfcal(
    distances: Path = typer.Argument(..., help="CSV from,to,distance[,sigma] in mm (header optional)."),
    sigma_d: float = typer.Option(0.01, "--sigma-d", help="Sigma (mm) for rows without a sigma."),
    propagation: str = typer.Option("both", "--propagation", help="sequential, rigorous or both."),
    mc: int = typer.Option(0, "--mc", help="Monte Carlo trials (GUM S1); 0 = none."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the Monte Carlo (recorded)."),
    mc_workers: int = typer.Option(1, "--mc-workers", min=1, max=64, help="Processes for a 4-station "
                                   "Monte Carlo, each with its own stream from the seed (SeedSequence.spawn): "
                                   "a seed reproduces its result for the same number of workers."),
    free_network: bool = typer.Option(False, "--free-network",
                                      help="Also give the free-network (minimum-trace) solution."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Self-calibrate n >= 4 multilateration stations from their mutual distances.

    Datum 3-2-1: M1 at the origin, M2 on +x, M3 in the xy plane (y > 0), M4 with z > 0,
    stations taken in natural name order. n = 4: closed form (docs/methods.md §8); more stations or
    repeated distances: weighted least squares. Uncertainty by the sequential propagation of
    the paper (eq. 5, n = 4 only), the rigorous one, and optionally Monte Carlo (--mc; with
    --mc-workers N split across N processes: reproducible for a given --seed and N).

    Example: fieldcal selfcal distances.csv --mc 100000 --json
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.multilat import selfcal_file
    from fieldcal.cli._output import print_json
    from fieldcal.cli.multilat_render import render_selfcal

    run = selfcal_file(distances, sigma_d=sigma_d, propagation=propagation, mc=mc, seed=seed,
                       mc_workers=mc_workers)
    if as_json:
        print_json(run.to_json(free_network))
        return
    render_selfcal(run.observations, run.result, run.summaries, run.monte_carlo, run.seed, run.residuals,
                   run.inner_trace, list(run.warnings), free_network, sigma_d)


# --------------------------------------------------------------------------- multilaterate


def multilaterate(
    stations: Path = typer.Argument(..., help="Stations: CSV name,x,y,z[,sx,sy,sz], layout YAML or selfcal JSON."),
    distances: Path = typer.Argument(..., help="CSV [target,]station,distance[,sigma] in mm."),
    sigma_d: float = typer.Option(0.01, "--sigma-d", help="Sigma (mm) for rows without a sigma."),
    side: str = typer.Option("+z", "--side",
                             help="Side of the stations' plane for 3 (or coplanar) stations: +z, -z, +x ... or x,y,z."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Locate targets from their distances to known stations (paper eq. 1).

    Least squares for more than 3 stations; with 3 (or coplanar) stations the mirror
    ambiguity is resolved by --side. The covariance combines the distance noise and the
    stations' covariance (from a selfcal JSON, or sx,sy,sz columns).

    Example: fieldcal multilaterate selfcal.json targets.csv --json
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.multilat import multilaterate_files, software
    from fieldcal.cli._output import print_json
    from fieldcal.cli.multilat_render import render_targets

    out, note = multilaterate_files(stations, distances, sigma_d=sigma_d, side=side)
    if as_json:
        print_json({"targets": out, "covariance_from": note, "units": "mm", "software": software()})
        return
    render_targets(out, note, side)


# --------------------------------------------------------------------------- layout


@layout_app.command("compare")
def layout_compare(
    layout: Optional[List[str]] = typer.Option(None, "--layout", help="tri-rectangular, regular-tetrahedron, general "
                                               "or a YAML FILE; repeat."),
    x2: Optional[float] = typer.Option(None, "--x2", help="Tri-rectangular M2 x (mm)."),
    y3: Optional[float] = typer.Option(None, "--y3", help="Tri-rectangular M3 y (mm)."),
    z4: Optional[float] = typer.Option(None, "--z4", help="Tri-rectangular M4 z (mm)."),
    edge: Optional[float] = typer.Option(None, "--edge", help="Regular tetrahedron edge (mm), default 5000."),
    sigma_d: float = typer.Option(0.01, "--sigma-d", help="Distance sigma (mm); the paper uses 0.010."),
    experiments: int = typer.Option(3, "--experiments", help="Experiments per layout (paper: 3)."),
    calibrations: int = typer.Option(10, "--calibrations", help="Calibrations per experiment (paper: 10)."),
    mc: int = typer.Option(200_000, "--mc", help="Trials of the large Monte Carlo run."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed (recorded)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Reproduce the paper's layout simulation (tables 2 and 3) beside the analytic figures.

    Per layout and experiment: mean value MV and sigma of each unknown, RSS of MV against the
    designed values and sigma_m^2; beside them sigma by the sequential (eq. 5) and rigorous
    propagation and a large Monte Carlo run; then which layout wins each criterion. Without
    --x2/--y3/--z4 the tri-rectangular pyramid takes the general layout's sizes when compared
    with it alone (paper table 3), else the tetrahedron's (table 2).

    Example: fieldcal layout compare --layout tri-rectangular --layout general --seed 1
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.multilat import compare_layouts, software
    from fieldcal.cli._output import print_json
    from fieldcal.cli.multilat_render import (
        PROPAGATION_LABEL,
        render_compare,
        study_json,
    )

    cmp = compare_layouts(layout or [], x2=x2, y3=y3, z4=z4, edge=edge, sigma_d=sigma_d, experiments=experiments,
                          calibrations=calibrations, mc=mc, seed=seed)
    if as_json:
        print_json({
            "sigma_d_mm": sigma_d, "seed": cmp.seed, "experiments": experiments, "calibrations": calibrations,
            "monte_carlo_trials": mc, "layouts": [study_json(s) for s in cmp.studies],
            "verdicts": [{"criterion": v.criterion, "winner": v.winner, "runner_up": v.runner_up,
                          "margin_pct": v.margin_pct, "values": v.values, "statement": v.sentence()}
                         for v in cmp.verdicts],
            "notes": cmp.notes, "propagation": PROPAGATION_LABEL, "units": "mm", "software": software()})
        return
    render_compare(cmp.studies, cmp.verdicts, cmp.notes, sigma_d, cmp.seed)


@layout_app.command("optimize")
def layout_optimize(
    criterion: str = typer.Option(..., "--criterion", help="variance-sum, inner-trace or volume."),
    volume: Optional[str] = typer.Option(None, "--volume",
                                         help="Measurement volume xmin,ymin,zmin,xmax,ymax,zmax (mm)."),
    bounds: str = typer.Option("0,0,0,5000,5000,5000", "--bounds", help="Box the stations must stay in (mm)."),
    min_spacing: float = typer.Option(500.0, "--min-spacing", help="Least distance between stations (mm)."),
    stations: int = typer.Option(4, "--stations", help="Number of stations."),
    sigma_d: float = typer.Option(0.01, "--sigma-d", help="Distance sigma (mm)."),
    starts: int = typer.Option(8, "--starts", help="Optimiser starts (paper layouts first, then random)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the random starts (recorded)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Optimise the station positions against a criterion (scipy SLSQP, several starts).

    variance-sum: sigma_m^2 of the 3-2-1 datum (eq. 8); inner-trace: trace of the minimum-trace
    covariance; volume: mean 3-D target uncertainty over --volume, counting the stations' own
    calibration covariance. Prints the optimum, its value and the paper layouts' values.

    Example: fieldcal layout optimize --criterion volume --volume 1000,1000,1000,4000,4000,4000 --json
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.layout import optimize_layout
    from fieldcal.app.multilat import software
    from fieldcal.cli._output import console, print_json
    from fieldcal.cli.multilat_render import render_optimize

    with console(stderr=True).status("optimising the layout ..."):
        opt = optimize_layout(criterion, volume=volume, bounds=bounds, min_spacing=min_spacing, stations=stations,
                              sigma_d=sigma_d, starts=starts, seed=seed)
    res, names = opt.result, opt.names
    if as_json:
        print_json({"criterion": criterion, "value": res.value, "unit": res.unit,
                    "stations": dict(zip(names, res.coordinates)), "stations_datum": dict(zip(names, res.datum)),
                    "standard_layouts": res.standard, "start_values": res.start_values,
                    "evaluations": res.evaluations, "bounds": opt.bounds, "volume": opt.volume,
                    "min_spacing_mm": min_spacing, "sigma_d_mm": sigma_d, "seed": opt.seed,
                    "software": software()})
        return
    render_optimize(res, criterion, names)


def register(app: typer.Typer) -> None:
    """Add selfcal, multilaterate and the layout group to the app."""
    app.command("selfcal")(selfcal)
    app.command("multilaterate")(multilaterate)
    app.add_typer(layout_app, name="layout")
