"""Multilateration commands: selfcal, layout compare/optimize, multilaterate (issue 6).

Only typer and the standard library at module level: numpy, rich and fieldcal.core are
imported inside the commands so that ``fieldcal --help`` stays fast.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Optional

import typer

from fieldcal.errors import GeometryError, InputError


layout_app = typer.Typer(name="layout", help="Compare and optimise station layouts for self-calibration.\n\n"
                         "Example: fieldcal layout compare --edge 5000 --json",
                         no_args_is_help=True, add_completion=False, rich_markup_mode=None)


# --------------------------------------------------------------------------- helpers


def _rng(seed: Optional[int]):
    """A PCG64 generator and the seed it was made from (drawn and recorded if not given)."""
    import numpy as np

    if seed is None:
        seed = int(np.random.SeedSequence().entropy % (2**63))
    return np.random.default_rng(seed), seed


def _software() -> str:
    from fieldcal import __version__

    return f"fieldcal {__version__}"


def _positive(value: float, flag: str) -> None:
    if not (value > 0 and math.isfinite(value)):
        raise InputError(f"{flag} must be a positive number of mm, got {value}", context=flag)


# --------------------------------------------------------------------------- selfcal


def selfcal(
    distances: Path = typer.Argument(..., help="CSV from,to,distance[,sigma] in mm (header optional)."),
    sigma_d: float = typer.Option(0.01, "--sigma-d", help="Sigma (mm) for rows without a sigma."),
    propagation: str = typer.Option("both", "--propagation", help="sequential, rigorous or both."),
    mc: int = typer.Option(0, "--mc", help="Monte Carlo trials (GUM S1); 0 = none."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the Monte Carlo (recorded)."),
    free_network: bool = typer.Option(False, "--free-network", help="Also give the free-network (minimum-trace) solution."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Self-calibrate n >= 4 multilateration stations from their mutual distances.

    Datum 3-2-1: M1 at the origin, M2 on +x, M3 in the xy plane (y > 0), M4 with z > 0,
    stations taken in natural name order. n = 4: closed form (domain.md §8); more stations or
    repeated distances: weighted least squares. Uncertainty by the sequential propagation of
    the paper (eq. 5, n = 4 only), the rigorous one, and optionally Monte Carlo.

    Example: fieldcal selfcal distances.csv --mc 100000 --json
    """
    import numpy as np

    from fieldcal.cli._output import print_json
    from fieldcal.cli.multilat_render import PROPAGATION_LABEL, render_selfcal
    from fieldcal.core import propagation as pr
    from fieldcal.core import selfcal as sc
    from fieldcal.io.distances import read_distances

    if propagation not in ("sequential", "rigorous", "both"):
        raise InputError(f"--propagation must be sequential, rigorous or both, got {propagation!r}",
                         context="--propagation")
    _positive(sigma_d, "--sigma-d")
    if mc < 0:
        raise InputError("--mc must be >= 0", context="--mc")
    records = read_distances(str(distances))
    obs = sc.observations(records, sigma_default=sigma_d)
    try:
        result = sc.calibrate(obs)
    except GeometryError as exc:
        raise GeometryError(exc.message, context=str(distances), hint=exc.hint) from None
    n = obs.n_stations
    if propagation == "sequential" and n != 4:
        raise InputError(f"the sequential propagation (paper eq. 5) exists only for the 4-station "
                         f"closed form; this network has {n} stations", context="--propagation",
                         hint="use --propagation rigorous")
    methods = ("sequential", "rigorous") if propagation == "both" else (propagation,)
    rng, seed = _rng(seed) if mc else (None, seed)
    summaries, mcres = pr.propagate(result, methods, mc_n=mc, rng=rng, seed=seed)
    warnings = []
    if "sequential" in summaries and "rigorous" in summaries:
        warnings = pr.disagreements(summaries["sequential"], summaries["rigorous"], obs.names)
    if mcres is not None and mcres.n_valid < mcres.n:
        warnings.append(f"{mcres.n - mcres.n_valid} of {mcres.n} Monte Carlo trials had no real "
                        "solution and were left out")
    if propagation == "both" and n != 4:
        warnings.append("sequential propagation not shown: it exists only for the 4-station closed form")
    inner = float(np.trace(result.free_covariance))
    resid, seen = {}, {}
    for k in range(len(obs.d)):
        label = obs.pair_label(k)
        seen[label] = seen.get(label, 0) + 1
        resid[label if seen[label] == 1 else f"{label}#{seen[label]}"] = float(result.residuals[k])
    if as_json:
        out = {
            "stations": {nm: result.coordinates[k] for k, nm in enumerate(obs.names)},
            "sigma": {m: {nm: s.sigma[k] for k, nm in enumerate(obs.names) if k > 0}
                      for m, s in summaries.items()},
            "variance_sum": {m: s.variance_sum for m, s in summaries.items()},
            "inner_constraint_trace": inner,
            "residuals": resid,
            "propagation": {m: PROPAGATION_LABEL[m] for m in summaries},
            "method": result.method, "dof": result.dof, "s0": result.s0,
            "sigma_d_default_mm": sigma_d, "units": "mm",
            "covariance": {"order": [f"{nm}.{ax}" for nm in obs.names for ax in "xyz"],
                           "matrix_mm2": result.covariance, "propagation": "rigorous"},
            "warnings": warnings, "software": _software(),
        }
        if mcres is not None:
            out["monte_carlo_info"] = {"trials": mcres.n, "valid": mcres.n_valid, "seed": seed,
                                       "generator": mcres.generator}
            out["inner_constraint_trace_monte_carlo"] = summaries["monte_carlo"].inner_trace
        if free_network:
            fs = np.sqrt(np.clip(np.diag(result.free_covariance), 0, None)).reshape(-1, 3)
            out["free_network"] = {"stations": {nm: result.free_coordinates[k] for k, nm in enumerate(obs.names)},
                                   "sigma": {nm: fs[k] for k, nm in enumerate(obs.names)},
                                   "trace": inner}
        print_json(out)
        return
    render_selfcal(obs, result, summaries, mcres, seed, resid, inner, warnings, free_network, sigma_d)


# --------------------------------------------------------------------------- multilaterate


def multilaterate(
    stations: Path = typer.Argument(..., help="Stations: CSV name,x,y,z[,sx,sy,sz], layout YAML or selfcal JSON."),
    distances: Path = typer.Argument(..., help="CSV [target,]station,distance[,sigma] in mm."),
    sigma_d: float = typer.Option(0.01, "--sigma-d", help="Sigma (mm) for rows without a sigma."),
    side: str = typer.Option("+z", "--side", help="Side of the stations' plane for 3 (or coplanar) stations: +z, -z, +x ... or x,y,z."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Locate targets from their distances to known stations (paper eq. 1).

    Least squares for more than 3 stations; with 3 (or coplanar) stations the mirror
    ambiguity is resolved by --side. The covariance combines the distance noise and the
    stations' covariance (from a selfcal JSON, or sx,sy,sz columns).

    Example: fieldcal multilaterate selfcal.json targets.csv --json
    """
    import numpy as np

    from fieldcal.cli._output import print_json
    from fieldcal.cli.multilat_render import render_targets
    from fieldcal.core.multilateration import locate
    from fieldcal.io.distances import read_stations, read_target_distances

    _positive(sigma_d, "--sigma-d")
    side_v = _parse_side(side)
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
    if as_json:
        print_json({"targets": out, "covariance_from": note, "units": "mm", "software": _software()})
        return
    render_targets(out, note, side)


def _parse_side(text: str):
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


# --------------------------------------------------------------------------- layout


def _load_layouts(names: List[str], x2, y3, z4, edge):
    import numpy as np

    from fieldcal.core import layout as lay
    from fieldcal.io.distances import read_stations

    names = names or ["tri-rectangular", "regular-tetrahedron"]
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


@layout_app.command("compare")
def layout_compare(
    layout: Optional[List[str]] = typer.Option(None, "--layout", help="tri-rectangular, regular-tetrahedron, general or a YAML FILE; repeat."),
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
    from fieldcal.cli._output import print_json
    from fieldcal.cli.multilat_render import PROPAGATION_LABEL, render_compare, study_json
    from fieldcal.core import layout as lay
    from fieldcal.core import propagation as pr

    _positive(sigma_d, "--sigma-d")
    for flag, v in (("--x2", x2), ("--y3", y3), ("--z4", z4), ("--edge", edge)):
        if v is not None:
            _positive(v, flag)
    if experiments < 1 or calibrations < 2 or mc < 0:
        raise InputError("need --experiments >= 1, --calibrations >= 2 and --mc >= 0")
    layouts = _load_layouts(layout or [], x2, y3, z4, edge)
    rng, seed = _rng(seed)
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
    if as_json:
        print_json({
            "sigma_d_mm": sigma_d, "seed": seed, "experiments": experiments, "calibrations": calibrations,
            "monte_carlo_trials": mc, "layouts": [study_json(s) for s in studies],
            "verdicts": [{"criterion": v.criterion, "winner": v.winner, "runner_up": v.runner_up,
                          "margin_pct": v.margin_pct, "values": v.values, "statement": v.sentence()}
                         for v in verdicts],
            "notes": notes, "propagation": PROPAGATION_LABEL, "units": "mm", "software": _software()})
        return
    render_compare(studies, verdicts, notes, sigma_d, seed)


@layout_app.command("optimize")
def layout_optimize(
    criterion: str = typer.Option(..., "--criterion", help="variance-sum, inner-trace or volume."),
    volume: Optional[str] = typer.Option(None, "--volume", help="Measurement volume xmin,ymin,zmin,xmax,ymax,zmax (mm)."),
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
    from fieldcal.cli._output import console, print_json
    from fieldcal.cli.multilat_render import render_optimize
    from fieldcal.core.layout_optimize import CRITERIA, optimize_layout
    from fieldcal.io.distances import parse_box

    if criterion not in CRITERIA:
        raise InputError(f"--criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}",
                         context="--criterion")
    _positive(sigma_d, "--sigma-d")
    if min_spacing < 0 or starts < 1 or stations < 4:
        raise InputError("need --min-spacing >= 0, --starts >= 1 and --stations >= 4")
    box = parse_box(bounds, "--bounds")
    vol = parse_box(volume, "--volume") if volume else None
    rng, seed = _rng(seed)
    with console(stderr=True).status("optimising the layout ..."):
        res = optimize_layout(criterion, n_stations=stations, bounds=box, volume=vol,
                              min_spacing=min_spacing, sigma_d=sigma_d, starts=starts, rng=rng)
    names = [f"M{k + 1}" for k in range(stations)]
    if as_json:
        print_json({"criterion": criterion, "value": res.value, "unit": res.unit,
                    "stations": dict(zip(names, res.coordinates)), "stations_datum": dict(zip(names, res.datum)),
                    "standard_layouts": res.standard, "start_values": res.start_values,
                    "evaluations": res.evaluations, "bounds": box, "volume": vol,
                    "min_spacing_mm": min_spacing, "sigma_d_mm": sigma_d, "seed": seed,
                    "software": _software()})
        return
    render_optimize(res, criterion, names)


def register(app: typer.Typer) -> None:
    """Add selfcal, multilaterate and the layout group to the app."""
    app.command("selfcal")(selfcal)
    app.command("multilaterate")(multilaterate)
    app.add_typer(layout_app, name="layout")
