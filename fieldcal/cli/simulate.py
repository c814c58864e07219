"""`fieldcal simulate`: a site description becomes a complete campaign folder."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate_command)


def simulate_command(
    site: str = typer.Argument(..., help="Site description (YAML): true points, station poses, noise, seed."),
    out: str = typer.Option(..., "--out", help="New campaign folder to write."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Simulate a campaign: exports in real layouts (SA, FARO CAM2, CSV, xlsx, Metrolog) and campaign.yaml.

    A template site is shipped in templates/site-seed-hall.yaml.

    Example: fieldcal simulate site.yaml --out HULL-SIM && fieldcal run HULL-SIM
    """
    from fieldcal.sim.site import load_site, simulate

    folder = simulate(load_site(site), out)
    files = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())
    if as_json:
        from fieldcal.cli._output import print_json

        print_json({"campaign": str(folder), "files": files})
    else:
        typer.echo(f"wrote {len(files)} files to {folder}; next: fieldcal run {folder}")
