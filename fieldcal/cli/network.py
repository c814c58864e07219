"""`fieldcal adjust` and `fieldcal export gama`: the network adjustment (docs/network.md)."""

from __future__ import annotations

from typing import Optional

import typer

export_app = typer.Typer(help="Write a network in another program's format (GNU Gama gama-local XML).\n\n"
                         "Example: fieldcal export gama templates/network/network.yaml -o net.xml",
                         no_args_is_help=True, rich_markup_mode=None)


def register(app: typer.Typer) -> None:
    app.command("adjust")(adjust_command)
    app.add_typer(export_app, name="export")


def adjust_command(
    network: str = typer.Argument(..., help="network.yaml: stations with their exports, instrument, datum."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    alpha: float = typer.Option(0.05, "--alpha", help="Level of the global test and family-wise level of the "
                                                       "outlier tests (Sidak)."),
    no_snoop: bool = typer.Option(False, "--no-snoop", help="Only flag outliers; do not remove them."),
    csv_dir: Optional[str] = typer.Option(None, "--csv", help="Also write points.csv, stations.csv and "
                                                              "observations.csv into DIR."),
) -> None:
    """Adjust every station and point of a tracker network in one weighted least-squares solution.

    Exit 0 when the global test passes and nothing is left flagged, 1 otherwise, 2 for bad input.

    Example: fieldcal adjust templates/network/network.yaml --csv out
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.network.service import run_adjust

    out = run_adjust(network, alpha=alpha, snoop=not no_snoop, csv_dir=csv_dir)
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json(out.json)
    else:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import console
        from fieldcal.network.report import render

        render(out, console=console())
    if not out.ok:
        raise typer.Exit(1)


@export_app.command("gama")
def export_gama_command(
    network: str = typer.Argument(..., help="network.yaml (levelled stations only)."),
    output: str = typer.Option(..., "-o", "--output", help="The gama-local XML file to write."),
) -> None:
    """Write the network as GNU Gama (gama-local) XML to cross-check it with an independent program.

    Example: fieldcal export gama templates/network/network.yaml -o net.xml
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.network.gama import export_gama

    summary = export_gama(network, output)
    typer.echo(summary, err=True)
