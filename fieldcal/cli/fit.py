"""`fieldcal fit`: an ad-hoc best fit of a measured point table onto nominals."""

from __future__ import annotations

import math
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    app.command("fit")(fit_command)


def fit_command(
    nominals: str = typer.Argument(...,
                                   help="Nominal points (target frame): name,x,y,z in mm, or any importable export."),
    measured: str = typer.Argument(...,
                                   help="Measured points (station frame): name,x,y,z in mm, or any importable export."),
    dof: str = typer.Option("tx,ty,tz,rx,ry,rz", "--dof",
                            help="Free parameters, from tx,ty,tz,rx,ry,rz,s; the others stay locked."),
    up: Optional[str] = typer.Option(None, "--up", help="Level: gravity-up X,Y,Z in the station frame (4-DOF fit)."),
    exclude: Optional[str] = typer.Option(None, "--exclude",
                                          help="Points left out of the fit (they still get residuals): P1,P2."),
    rms_tol: Optional[float] = typer.Option(None, "--rms-tol", help="RMS tolerance, mm."),
    max_tol: Optional[float] = typer.Option(None, "--max-tol", help="Tolerance on the largest residual, mm."),
    fmt: str = typer.Option("auto", "--format",
                            help="Export format of both files: auto|sa|faro|xyz|csv|xlsx|spherical."),
    units: Optional[str] = typer.Option(None, "--units",
                                        help="Length unit of files that state none: mm|m|in (plain tables: mm)."),
    round_no: Optional[int] = typer.Option(None, "--round", min=1,
                                           help="Which round of MEASURED when it holds several (repeated names)."),
    station: Optional[str] = typer.Option(None, "--station", help="Which station of a file that holds several."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Best-fit MEASURED onto NOMINALS by point name and print the residuals.

    The transform maps MEASURED into the NOMINALS frame; residual = transformed measured
    minus nominal, mm. Exit code 1 when a tolerance fails.

    Example: fieldcal fit nominals.csv station3.csv --rms-tol 0.05 --max-tol 0.1
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.fitting import fit_point_tables
    from fieldcal.cli._output import parse_floats, parse_names

    free = parse_names(dof)
    up_vec = parse_floats(up, 3, "--up") if up else None
    read = {"fmt": fmt, "units": units, "round": round_no, "station": station}
    result = fit_point_tables(
        nominals, measured, free=free, up=up_vec, exclude=parse_names(exclude), rms_tol=rms_tol, max_tol=max_tol,
        read=read,
    )
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json(result.to_json())
    else:
        render_fit(result)
    if result.outcome == "fail":
        raise typer.Exit(1)


def render_fit(result) -> None:
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table

    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import console, outcome_style

    fr = result.fit
    out = console()
    table = Table(title=f"Best fit: {result.measured_path} -> {result.nominals_path} (mm)")
    for col in ("point", "dx", "dy", "dz", "|d|", "used"):
        table.add_column(col, justify="left" if col in ("point", "used") else "right")
    for row in fr.residual_table():
        table.add_row(
            row["point"],
            f"{row['dx']:+.4f}",
            f"{row['dy']:+.4f}",
            f"{row['dz']:+.4f}",
            f"{row['d']:.4f}",
            "yes" if row["used"] else "excluded",
            style=None if row["used"] else "dim",
        )
    out.print(table)

    T = fr.transform
    seq, ang = T.euler("ZYX")
    out.print("transform (measured -> nominals): p_nominal = s R p_measured + t")
    for i, row in enumerate(T.R):
        out.print(("  R = " if i == 0 else "      ") + "  ".join(f"{v:+.9f}" for v in row))
    out.print(f"  rotation as Euler {'-'.join(seq)} (intrinsic, R = Rz(a) Ry(b) Rx(c)):")
    out.print(f"      a {math.degrees(ang[0]):+.6f}  b {math.degrees(ang[1]):+.6f}  c {math.degrees(ang[2]):+.6f} deg")
    out.print(f"  t = {T.t[0]:+.4f} {T.t[1]:+.4f} {T.t[2]:+.4f} mm   s = {T.scale:.9f}")
    outcome = result.outcome
    style = outcome_style(outcome)
    judged = fr.tolerance.rms_mm is not None or fr.tolerance.max_mm is not None
    label = outcome.upper() if (judged or outcome == "warn") else "REPORTED"
    out.print(
        f"[{style}]{label}[/{style}]  RMS {fr.rms:.4f} mm  max {fr.max_abs:.4f} mm  "
        f"points {fr.n_points}  redundancy {fr.dof}  free {','.join(fr.free)}"
        + (f"  level up {tuple(round(u, 6) for u in fr.up)}" if fr.up else "")
    )
    for w in result.warnings:
        out.print(f"[yellow]warning: {w}[/yellow]")
    out.print(f"rule: {fr.tolerance.rule()}")
    if result.only_nominal:
        out.print(f"only in nominals (not fitted): {', '.join(result.only_nominal)}")
    if result.only_measured:
        out.print(f"only in measured (not fitted): {', '.join(result.only_measured)}")
