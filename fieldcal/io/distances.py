"""Readers for multilateration inputs: distance tables and station files.

- Distances between stations: ``from,to,distance[,sigma]``.
- Distances from stations to targets: ``[target,]station,distance[,sigma]``.
- Stations: ``name,x,y,z[,sx,sy,sz]`` as CSV, a YAML layout (``stations: {M1: [x, y, z]}``,
  see templates/layout.yaml) or the JSON printed by ``fieldcal selfcal --json`` (with its
  covariance).

Delimited text: UTF-8 with or without BOM (Latin-1 fallback), CR/LF/CRLF, comment lines
(``#``, ``//``, ``;``, ``%``), blank lines, an optional header row, separators ``,`` ``;``
TAB or runs of spaces. Lengths in mm unless the header says otherwise (``distance_m``,
``distance [m]``, ``sigma_um`` ...). Every error names ``file:line:col``.
"""

from __future__ import annotations

import io
import json
import math
import re
from dataclasses import dataclass

from fieldcal import yamlfile
from fieldcal.errors import FormatError, InputError, RecipeError
from fieldcal.io import xlsxsheet
from fieldcal.io.profiles import split_unit, unit_factor
from fieldcal.io.text import choose_decimal, is_comment, is_number, load, parse_number, read_bytes, split_cells
from fieldcal.io.xlsx import check_zip, require_defusedxml
from fieldcal.io.xlsx_check import check_workbook

_NUM = re.compile(r"^[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?$")

ALIASES = {
    "from": ("from", "station_from", "from_station", "a", "station1", "station_a", "i"),
    "to": ("to", "station_to", "to_station", "b", "station2", "station_b", "j"),
    "target": ("target", "point", "target_name", "t"),
    "station": ("station", "stn", "m", "station_name"),
    "distance": ("distance", "dist", "d", "length", "range"),
    "sigma": ("sigma", "sd", "std", "u", "uncertainty", "s", "sigma_d"),
    "name": ("name", "station", "id", "point"),
    "x": ("x",), "y": ("y",), "z": ("z",),
    "sx": ("sx", "sigma_x", "ux"), "sy": ("sy", "sigma_y", "uy"), "sz": ("sz", "sigma_z", "uz"),
}


def _text_lines(path: str) -> list[str]:
    """The table's lines: a delimited text file, or the first sheet of an .xlsx workbook
    (read safely: defusedxml, zip bounds, read-only), its rows joined with ';'."""

    raw = read_bytes(path)
    if raw[:4] != b"PK\x03\x04":
        return load(path).text.split("\n")


    check_zip(raw, path)

    def joined(rows) -> list[str]:
        out = []
        for row in rows:
            cells = ["" if v is None else (repr(v) if isinstance(v, float) else str(v)) for v in row]
            while cells and cells[-1] == "":
                cells.pop()
            out.append(";".join(c.replace(";", ",") for c in cells))
        return out

    check_workbook(raw, path)  # cells checked before any reader parses them (file[sheet]!cell)

    try:  # the importers' direct sheet reader; openpyxl for anything it does not take
        book = xlsxsheet.open_book(raw)
        if book.sheetnames:
            return joined(book.rows(book.sheetnames[0]))
    except xlsxsheet.Unsupported:
        pass
    require_defusedxml()
    from openpyxl import load_workbook  # lazy import: openpyxl only for a distance table in .xlsx

    try:
        wb = load_workbook(io.BytesIO(raw), read_only=True, data_only=True)
    except Exception as exc:  # noqa: BLE001 - a broken workbook is bad input, not a crash
        raise FormatError(f"not a readable .xlsx workbook ({type(exc).__name__})", context=path) from None
    try:
        ws = wb.worksheets[0]
        try:
            return joined(ws.iter_rows(values_only=True))
        except Exception as exc:  # noqa: BLE001 - what check_workbook cannot foresee
            raise FormatError(f"the sheet cannot be read ({type(exc).__name__})",
                              context=f"{path}[{ws.title}]") from None
    finally:
        wb.close()


def _sep(line: str) -> str | None:
    for s in (",", ";", "\t"):
        if s in line:
            return s
    return None


def _cells(line: str, sep: str | None) -> list[str]:
    """The stripped cells of a line by the importers' rules (text.split_cells: a quoted cell
    loses its quotes), trailing empty cells dropped; cell k is column k + 1 in errors."""
    out = [c.strip() for c in split_cells(line, sep)]
    while out and not out[-1]:
        out.pop()
    return out


@dataclass(frozen=True)
class Row:
    """One data row: cells by field name, and where it came from."""

    values: dict
    where: str


def read_rows(path: str, layouts: list[tuple[str, ...]], required: set[str],
              numeric: set[str]) -> list[Row]:
    """Read a delimited table into rows of named fields.

    layouts  : accepted column orders without a header, longest first
    required : fields that must be present; numeric: fields converted to float (mm)
    """
    lines = [(n, ln) for n, ln in enumerate(_text_lines(str(path)), 1) if not is_comment(ln)]
    if not lines:
        raise FormatError("no data rows (only blank or comment lines)", context=str(path))
    sep = _sep(lines[0][1])
    header = _cells(lines[0][1], sep)
    fields: list[str | None]
    scale: dict[str, float] = {}

    def numeric_cell(c: str) -> bool:
        return is_number(c) or (sep != "," and is_number(c, "comma"))

    if any(numeric_cell(c) for c in header):
        n0 = len(header)

        def numbers_fit(lay):
            return all(numeric_cell(c) for f, c in zip(lay, header) if f in numeric)

        fit = ([lay for lay in layouts if len(lay) == n0 and numbers_fit(lay)]
               or [lay for lay in layouts if len(lay) <= n0 and numbers_fit(lay)])
        if not fit:
            raise FormatError(f"expected columns {', '.join(layouts[-1])}, found {n0} cells",
                              context=f"{path}:{lines[0][0]}")
        fields = list(fit[0])
        data = lines
    else:
        fields = []
        for col, cell in enumerate(header, 1):
            where = f"{path}:{lines[0][0]}:{col}"
            name, unit = _header_field(cell, {f for lay in layouts for f in lay})
            if name is None and cell:
                raise FormatError(f"unknown column '{cell}'", context=where,
                                  hint="columns: " + ", ".join(sorted({f for lay in layouts for f in lay})))
            fields.append(name)
            if unit:
                scale[name] = unit_factor(unit, where)
        missing = required - set(fields)
        if missing:
            raise FormatError("header lacks column(s) " + ", ".join(sorted(missing)),
                              context=f"{path}:{lines[0][0]}")
        data = lines[1:]
    split = [(n, _cells(ln, sep)) for n, ln in data]
    number_cols = [k for k, f in enumerate(fields) if f in numeric]
    decimal = choose_decimal([c[k] for _, c in split[:200] for k in number_cols if k < len(c)],
                             sep, "auto", str(path))
    rows = []
    for n, cells in split:
        vals: dict = {}
        for k, field in enumerate(fields):
            if field is None:
                continue
            text = cells[k] if k < len(cells) else ""
            where = f"{path}:{n}:{k + 1}"
            if field in numeric:
                if not text:
                    if field in required:
                        raise FormatError(f"missing '{field}'", context=where)
                    vals[field] = None
                    continue
                vals[field] = parse_number(text, field, where, decimal) * scale.get(field, 1.0)
            else:
                if not text and field in required:
                    raise FormatError(f"missing '{field}'", context=where)
                vals[field] = text
        if len(cells) > len(fields):
            raise FormatError(f"{len(cells)} cells, expected at most {len(fields)}",
                              context=f"{path}:{n}:{len(fields) + 1}")
        rows.append(Row(vals, f"{path}:{n}"))
    if not rows:
        raise FormatError("a header but no data rows", context=str(path))
    return rows


def _header_field(cell: str, allowed=None):
    """(field, unit) of a header cell such as ``distance``, ``distance_m``, ``sigma [um]``
    (units: profiles.split_unit and the one unit table, profiles.UNITS_MM)."""
    base = cell.strip().lower().replace(" ", "_")
    unit = None
    if not any(base in names for names in ALIASES.values()):
        base, unit = split_unit(cell.strip().lower())
        if unit is None:
            return None, None
        base = base.strip("_ ").replace(" ", "_")
    for field, names in ALIASES.items():
        if base in names and (allowed is None or field in allowed):
            return field, unit
    return None, None


def read_distances(path: str) -> list[tuple]:
    """Station-to-station distances -> records ``(from, to, d_mm, sigma_mm|None, 'file:line')``."""
    rows = read_rows(path, [("from", "to", "distance", "sigma"), ("from", "to", "distance")],
                     {"from", "to", "distance"}, {"distance", "sigma"})
    return [(r.values["from"], r.values["to"], r.values["distance"], r.values.get("sigma"), r.where)
            for r in rows]


def read_target_distances(path: str) -> list[tuple]:
    """Target distances -> records ``(target, station, d_mm, sigma_mm|None, 'file:line')``.

    Without a target column every row belongs to one target named ``T``.
    """
    rows = read_rows(path, [("target", "station", "distance", "sigma"),
                            ("target", "station", "distance"), ("station", "distance", "sigma"),
                            ("station", "distance")], {"station", "distance"},
                     {"distance", "sigma"})
    return [(r.values.get("target") or "T", r.values["station"], r.values["distance"],
             r.values.get("sigma"), r.where) for r in rows]


@dataclass(frozen=True)
class StationFile:
    """Stations read from a file.

    names       : in file order
    coordinates : list of (x, y, z) mm
    covariance  : (3n x 3n) nested list mm^2, or None
    title       : the layout's name (YAML ``name``) or the file name
    where       : 'file:line' per station where known
    """

    names: tuple
    coordinates: list
    covariance: list | None
    title: str
    where: tuple


def read_stations(path: str) -> StationFile:
    """Stations from CSV (``name,x,y,z[,sx,sy,sz]``), YAML layout or selfcal JSON."""
    p = str(path)
    low = p.lower()
    if low.endswith((".yaml", ".yml")):
        return _stations_yaml(p)
    if low.endswith(".json"):
        return _stations_json(p)
    rows = read_rows(p, [("name", "x", "y", "z", "sx", "sy", "sz"), ("name", "x", "y", "z")],
                     {"name", "x", "y", "z"}, {"x", "y", "z", "sx", "sy", "sz"})
    names = tuple(r.values["name"] for r in rows)
    _unique(names, [r.where for r in rows])
    coords = [[r.values["x"], r.values["y"], r.values["z"]] for r in rows]
    cov = None
    if any(r.values.get("sx") is not None for r in rows):
        n = len(rows)
        cov = [[0.0] * (3 * n) for _ in range(3 * n)]
        for k, r in enumerate(rows):
            for ax, f in enumerate(("sx", "sy", "sz")):
                s = r.values.get(f)
                if s is None or s < 0:
                    raise FormatError(f"station {names[k]} needs a non-negative {f}", context=r.where)
                cov[3 * k + ax][3 * k + ax] = s * s
    return StationFile(names, coords, cov, p, tuple(r.where for r in rows))


def _unique(names, wheres):
    seen = {}
    for nm, w in zip(names, wheres):
        if nm in seen:
            raise FormatError(f"station {nm} appears twice (first at {seen[nm]})", context=w)
        seen[nm] = w


def _xyz(value, where: str, scale: float) -> list:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise FormatError("expected [x, y, z]", context=where)
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise FormatError(f"expected a number, found {v!r}", context=where)
        out.append(float(v) * scale)
    return out


def _stations_yaml(path: str) -> StationFile:
    try:
        doc, _, _ = yamlfile.load_bytes(read_bytes(path), path)
    except RecipeError as exc:
        raise FormatError(f"invalid YAML: {exc.message.removeprefix('not valid YAML: ')}",
                          context=exc.context) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("stations"), dict) or not doc["stations"]:
        raise FormatError("a layout file needs a 'stations' mapping of name: [x, y, z]", context=path)
    factor = unit_factor(str(doc.get("unit", "mm")), f"{path}: unit")
    st = doc["stations"]
    names = tuple(str(k) for k in st)
    coords = [_xyz(st[k], f"{path}: stations.{k}", factor) for k in st]
    return StationFile(names, coords, None, str(doc.get("name", path)),
                       tuple(f"{path}: stations.{k}" for k in st))


def _stations_json(path: str) -> StationFile:
    tf = load(path)
    try:
        doc = json.loads(tf.text)
    except json.JSONDecodeError as exc:
        raise FormatError(f"invalid JSON: {exc.msg}", context=f"{path}:{exc.lineno}:{exc.colno}") from None
    except (ValueError, RecursionError) as exc:  # a 5,000-digit number, nesting too deep
        raise FormatError(f"invalid JSON: {str(exc)[:80]}", context=path) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("stations"), dict):
        raise FormatError("expected an object with 'stations' (the output of fieldcal selfcal --json)",
                          context=path)
    st = doc["stations"]
    names = tuple(st)
    coords = [_xyz(st[k], f"{path}: stations.{k}", 1.0) for k in names]
    cov = None
    c = doc.get("covariance")
    if isinstance(c, dict):
        order, mat = c.get("order"), c.get("matrix_mm2")
        want = [f"{nm}.{ax}" for nm in names for ax in "xyz"]
        if order != want or not isinstance(mat, list) or len(mat) != len(want):
            raise FormatError("covariance does not match the stations", context=f"{path}: covariance")
        cov = mat
    return StationFile(names, coords, cov, path, tuple(f"{path}: stations.{k}" for k in names))


def parse_box(text: str, what: str) -> tuple[float, ...]:
    """``xmin,ymin,zmin,xmax,ymax,zmax`` (mm) from an option value."""
    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    if len(parts) != 6 or not all(_NUM.match(p) for p in parts):
        raise InputError(f"{what} needs six numbers xmin,ymin,zmin,xmax,ymax,zmax (mm), got {text!r}",
                         context=what)
    v = tuple(float(p) for p in parts)
    if not all(v[k] < v[k + 3] for k in range(3)):
        raise InputError(f"{what}: each min must be below its max, got {text!r}", context=what)
    return v
