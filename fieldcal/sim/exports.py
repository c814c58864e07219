"""Writers for simulated tracker exports, in the layouts real software writes (docs/formats.md).

Each writer takes rounds of ``{point: (x, y, z)}`` in mm (station frame) and returns bytes.
Text is written in full precision needed for micrometre work (6 decimals, i.e. nm).
"""

from __future__ import annotations

import io


def _fmt(v: float) -> str:
    return f"{v:.6f}"


def spatialanalyzer(rounds: list[dict], frame: str, collection: str = "SIM") -> bytes:
    """SA ASCII export with header comments; one file may hold several rounds (repeated names)."""
    lines = [
        "// SpatialAnalyzer SA 2022.2.0624.7 ( x64 )  ",
        f"// Points Relative to Coordinate Frame 'Frames::{frame}'",
        "// AXES = CARTESIAN: X,  Y,  Z (mm)",
        "// Collection,  Group,  Point,  X,  Y,  Z",
        "",
    ]
    for k, pts in enumerate(rounds, start=1):
        for name, (x, y, z) in pts.items():
            lines.append(f"{collection},  round {k},  {name},  {_fmt(x)},  {_fmt(y)},  {_fmt(z)}")
    return ("\n".join(lines) + "\n").encode("utf-8")


def _thousands(v: float) -> str:
    return f"{v:,.6f}"


def faro_cam2(points: dict, station_no: int = 1, probe_mm: float = 38.1) -> bytes:
    """FARO CAM2 point-feature export (one round): TAB, CRLF, padded cells, thousands separators."""
    header = ["Enabled", "Feature", "ID", "x", "y", "z", "i", "j", "k", "Dev From Fit", "Device Position",
              "Probe", "Device Name"]
    rows = [header]
    for name, (x, y, z) in points.items():
        rows.append(["Checked", name, "1", _thousands(x), _thousands(y), _thousands(z), " ", " ", " ",
                     "0.0000", f"Device Position {station_no}", f"{probe_mm:g}", "SIM0001"])
    widths = [max(len(r[c]) for r in rows) for c in range(len(header))]
    text = "\r\n".join("\t".join(cell.ljust(w) for cell, w in zip(r, widths)) for r in rows) + "\r\n"
    return text.encode("utf-8")


def csv_table(rounds: list[dict]) -> bytes:
    """Generic CSV with a header row ``name,x,y,z`` (mm), rounds as repeated names."""
    out = ["name,x,y,z"]
    for pts in rounds:
        for name, (x, y, z) in pts.items():
            out.append(f"{name},{_fmt(x)},{_fmt(y)},{_fmt(z)}")
    return ("\n".join(out) + "\n").encode("utf-8")


def metrolog_xyz(points: dict, decimal_comma: bool = False) -> bytes:
    """Metrolog ``name;x;y;z;;;;`` (CRLF, no header), optionally with a decimal comma."""
    def f(v):
        s = _fmt(v)
        return s.replace(".", ",") if decimal_comma else s

    return "".join(f"{n};{f(x)};{f(y)};{f(z)};;;;\r\n" for n, (x, y, z) in points.items()).encode("utf-8")


def workbook(rounds: list[dict], title: str) -> bytes:
    """An .xlsx with a merged title row, a header row and one sheet per round."""
    from openpyxl import (
        Workbook,  # lazy import: openpyxl only when a workbook export is simulated
    )

    wb = Workbook()
    wb.remove(wb.active)
    for k, pts in enumerate(rounds, start=1):
        ws = wb.create_sheet(f"Round {k}")
        ws["A1"] = title
        ws.merge_cells("A1:D1")
        ws.append([])
        ws.append(["Point", "X (mm)", "Y (mm)", "Z (mm)"])
        for name, (x, y, z) in pts.items():
            ws.append([str(name), float(x), float(y), float(z)])
    buf = io.BytesIO()
    wb.save(buf)
    return buf.getvalue()
