"""`fieldcal simulate`: a site description becomes a complete campaign folder."""

from __future__ import annotations

from typing import Optional

import typer

from fieldcal.errors import InputError


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate_command)


def simulate_command(
    site: str = typer.Argument(..., help="Site description (YAML): true points, station poses, noise, seed."),
    out: Optional[str] = typer.Option(None, "--out", help="New campaign folder to write (not with --runs)."),
    runs: Optional[int] = typer.Option(None, "--runs", help="Simulate and run the site N times; print per step "
                                       "the fraction of honest campaigns that pass."),
    seed: Optional[int] = typer.Option(None, "--seed", help="First seed of --runs (default: the site's)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Simulate a campaign: exports in real layouts (SA, FARO CAM2, CSV, xlsx, Metrolog) and campaign.yaml.

    With --runs N: simulate and run the site N times (seeds S, S+1, ...) and print, per step,
    the fraction of honest campaigns that pass beside the false-fail risk the campaign states.
    A template site is shipped in templates/site-seed-hall.yaml.

    Example: fieldcal simulate site.yaml --out HULL-SIM && fieldcal run HULL-SIM
    Example: fieldcal simulate site.yaml --runs 50
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.sim.site import load_site, simulate

    if runs is not None:
        if out is not None:
            raise InputError("--runs and --out do not go together", hint="--runs runs in a temporary folder")
        _runs(load_site(site), runs, seed, as_json)
        return
    if out is None:
        raise InputError("give --out DIR (a new campaign folder) or --runs N")
    if seed is not None:
        raise InputError("--seed goes with --runs; a site states its own seed")
    folder = simulate(load_site(site), out)
    files = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json({"campaign": str(folder), "files": files})
    else:
        typer.echo(f"wrote {len(files)} files to {folder}; next: fieldcal run {folder}")


def _runs(site, runs: int, seed, as_json: bool) -> None:
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.simulated_runs import simulate_runs
    from fieldcal.cli._output import console

    err = console(stderr=True)
    res = simulate_runs(site, runs, seed, on_run=lambda k, s, o: err.print(f"run {k}/{runs} (seed {s}): {o}"))
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json(res)
        return
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table

    t = Table(title=f"{res['site']}: {runs} honest campaigns (seeds {res['seeds'][0]}-{res['seeds'][1]}); "
                    "steps with a tolerance")
    for c in ("step", "passes", "stated false-fail"):
        t.add_column(c, justify="left" if c == "step" else "right", overflow="fold")
    for key, row in res["steps"].items():
        if row["stated_false_fail"] is None and not row["fail"]:
            continue  # steps without a tolerance that never failed
        st = "" if row["stated_false_fail"] is None else f"{100 * row['stated_false_fail']:.1f} %"
        t.add_row(key, f"{100 * row['pass_fraction']:.0f} % +- {100 * row['sampling_error']:.0f}", st)
    out = console()
    out.print(t)
    out.print(f"campaigns failed: {res['campaigns_failed']} of {runs} ({100 * res['observed_false_fail']:.1f} % "
              f"+- {100 * res['sampling_error']:.1f}); the campaigns state "
              f"{100 * res['stated_campaign_false_fail']:.1f} % on average")
