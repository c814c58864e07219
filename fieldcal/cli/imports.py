"""Import command: tracker exports to observations (docs/formats.md)."""

from __future__ import annotations

import os
import sys
from typing import List, Optional

import typer


def register(app: typer.Typer) -> None:
    """Add ``fieldcal import`` to the app."""
    app.command("import")(import_command)


def import_command(
    files: List[str] = typer.Argument(..., help="Export files; several files are rounds in the order given."),
    fmt: str = typer.Option("auto", "--format", help="auto|sa|faro|xyz|csv|xlsx|spherical."),
    profile: Optional[str] = typer.Option(None, "--profile", help="Import profile: a preset (sa, faro, metrolog, "
                                          "csv, xlsx, spherical, vstars) or a YAML file."),
    units: Optional[str] = typer.Option(None, "--units",
                                        help="Length unit of the file when it does not state one: mm|m|in."),
    angles: Optional[str] = typer.Option(None, "--angles", help="Angle unit of spherical readings: deg|gon|rad."),
    hz: Optional[str] = typer.Option(None, "--hz", help="Horizontal angle direction seen from above: ccw|cw."),
    vertical: Optional[str] = typer.Option(None, "--vertical",
                                           help="Vertical angle: zenith (0 = up) or elevation (0 = level)."),
    columns: Optional[str] = typer.Option(None, "--columns", help="Column map, e.g. name,x,y,z,skip,sx,sy,sz."),
    sheet: Optional[str] = typer.Option(None, "--sheet", help="Excel: read only this sheet."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    csv_out: Optional[str] = typer.Option(None, "--csv", help="Write a normalised name,x,y,z table (mm) to this file."),
) -> None:
    """Read tracker exports and show the observations they hold (x y z in mm, station frame).

    Formats: SpatialAnalyzer ASCII, FARO CAM2, Metrolog .xyz, CSV/TSV (incl. V-STARS), Excel,
    spherical readings. The format is detected (with the reason shown) unless --format is
    given; units come from the file, the profile or --units, never from a guess. A bad cell
    stops the import with file:line:col and nothing from that file is used.

    Example: fieldcal import exports/out-r1.txt --json
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.io import ImportOptions, load_profile, parse_columns, read_exports

    base = load_profile(profile) if profile else ImportOptions()
    flags = dict(format=None if fmt == "auto" and base.format != "auto" else fmt, units=units, angles=angles,
                 hz=hz, vertical=vertical, sheet=sheet,
                 columns=parse_columns(columns, "--columns") if columns else None)
    result = read_exports(files, base, **flags)
    if csv_out:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.io.csvout import write_points_csv

        many = len(result.round_numbers()) > 1 or len(result.station_names()) > 1
        write_points_csv(csv_out, result.names, result.xyz,
                         result.rounds if many else None, result.stations if many else None)
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json(to_json(result))
    elif not csv_out:
        render(result)
    else:
        _summary(result, stderr=True)


def _sheet(result, i: int) -> str:
    """The sheet an observation came from (xlsx), else ''."""
    # lazy import (start-up time): numpy stays off `fieldcal --help`
    import numpy as np

    k = int(result.file_index[i])
    table = result.tables[k] if k < len(result.tables) else None
    if table is None or not table.sheets:
        return ""
    local = i - int(np.searchsorted(result.file_index, k))
    return table.sheets[local] if 0 <= local < len(table.sheets) else ""


def to_json(result) -> dict:
    files = {f.path: f.sha256 for f in result.files}
    obs = []
    for i in range(len(result)):
        path = result.files[int(result.file_index[i])].path
        item = {"station": result.stations[i], "round": int(result.rounds[i]), "point": result.names[i],
                "x": float(result.xyz[i, 0]), "y": float(result.xyz[i, 1]), "z": float(result.xyz[i, 2])}
        if result.sigma is not None:
            item["sigma"] = [float(v) for v in result.sigma[i]]
        item["source"] = {"file": path, "sha256": files[path], "line": int(result.lines[i])}
        sheet = _sheet(result, i)
        if sheet:
            item["source"]["sheet"] = sheet  # xlsx: the line is the row of that sheet
        obs.append(item)
    return {"format": result.format, "units": "mm", "source_units": result.units, "reason": result.reason,
            "frame": result.frame, "warnings": list(result.warnings),
            "files": [{"file": f.path, "sha256": f.sha256, "bytes": len(f.raw)} for f in result.files],
            "points": result.point_count, "rounds": len(result.round_numbers()),
            "stations": result.station_names(), "observations": obs}


def render(result) -> None:
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table
    from rich.text import Text

    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import console

    out = console()
    table = Table(title="Observations (mm, station frame)")
    for col in ("station", "round", "point", "x", "y", "z", "source"):
        numeric = col in ("round", "x", "y", "z")
        table.add_column(col, justify="right" if numeric else "left", no_wrap=numeric)
    limit = 200
    for i in range(min(len(result), limit)):
        path = os.path.basename(result.files[int(result.file_index[i])].path)
        table.add_row(Text(result.stations[i]), str(int(result.rounds[i])), Text(result.names[i]),
                      *(f"{v:.4f}" for v in result.xyz[i]), Text(f"{path}:{int(result.lines[i])}"))
    out.print(table, markup=False)
    if len(result) > limit:
        out.print(f"... {len(result) - limit} more rows (use --json or --csv for all)", markup=False)
    _summary(result)


def _summary(result, stderr: bool = False) -> None:
    lines = [f"points {result.point_count}  rounds {len(result.round_numbers())}  "
             f"stations {len(result.station_names())}  units {result.units} (shown in mm)  "
             f"format {result.format}: {result.reason}"]
    if result.frame:
        lines.append(f"frame {result.frame}")
    warnings = [f"warning: {w}" for w in result.warnings]
    if stderr:  # plain lines: --csv needs no rich console (start-up, docs/startup-and-import.md)
        sys.stderr.write("".join(line + "\n" for line in lines + warnings))
        return
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import console

    out = console()
    for line in lines:
        out.print(line, markup=False)
    err = console(stderr=True)
    for w in warnings:
        err.print(w, markup=False)
