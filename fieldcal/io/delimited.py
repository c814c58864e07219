"""Delimited text: generic CSV/TSV (header detection or a column map, sigma columns), spherical
readings (Hz, V or El, D; their conventions in fieldcal/io/spherical.py) and Metrolog-style
``name;x;y;z;;;;`` files (decimal comma where the file uses one).

Header cells are matched against a vocabulary (``name``/``Point``, ``X (mm)``, ``sigma_x``,
``Hz``, ``V``/``El``, ``D`` ...); a unit in brackets sets the file's unit. The reading itself
is done by :func:`fieldcal.io.columns.read_table`.
"""

from __future__ import annotations

import os
from dataclasses import replace

from fieldcal.errors import FormatError, InputError
from fieldcal.io.columns import Layout, read_table
from fieldcal.io.observations import Table
from fieldcal.io.profiles import SEPARATORS, ImportOptions, split_unit
from fieldcal.io.spherical import ANGLES_HINT, HZ_HINT, implausible_vertical, vertical_convention
from fieldcal.io.text import TextFile, data_lines, split_cells

ROLES = {
    "name": ("name", "point", "pointname", "point name", "point id", "pt", "id", "label", "target"),
    "x": ("x",), "y": ("y",), "z": ("z",),
    "sx": ("sx", "sigmax", "sigma x", "sigma_x", "sig_x", "ux", "u_x", "std_x", "stdx", "σx"),
    "sy": ("sy", "sigmay", "sigma y", "sigma_y", "sig_y", "uy", "u_y", "std_y", "stdy", "σy"),
    "sz": ("sz", "sigmaz", "sigma z", "sigma_z", "sig_z", "uz", "u_z", "std_z", "stdz", "σz"),
    "hz": ("hz", "ha", "horizontal angle", "azimuth", "az"),
    "v": ("v", "va", "zenith", "zenith angle", "vertical angle"),
    "el": ("el", "elevation", "elev", "elevation angle"),
    "d": ("d", "dist", "distance", "sd", "slope distance", "range"),
    "station": ("station", "stn", "station name", "instrument", "device position"),
    "round": ("round", "epoch"),
    "time": ("time", "timestamp", "time stamp", "date", "datetime"),
    "comment": ("comment", "comments", "note", "notes", "remark", "description"),
}
_LOOKUP = {alias: role for role, aliases in ROLES.items() for alias in aliases}
LENGTH_ROLES = ("x", "y", "z", "sx", "sy", "sz", "d")


def role_of(header_cell: str) -> tuple[str | None, str | None]:
    """(role, unit) for one header cell: ``'X (mm)'`` -> ``('x', 'mm')``."""
    text, unit = split_unit(header_cell.strip().strip('"'))
    return _LOOKUP.get(text.lower().replace("_", " ").strip()), unit


def header_layout(cells: list[str]) -> tuple[tuple[str, ...], str | None, str | None] | None:
    """Column roles, length unit and angle unit from a header row, or None if it is not one."""
    roles, lengths, angles = [], set(), set()
    for cell in cells:
        role, unit = role_of(cell)
        if role is None or role in roles:
            role = "skip"
        roles.append(role)
        if unit and role in LENGTH_ROLES:
            lengths.add(unit.lower())
        elif unit and role in ("hz", "v", "el"):
            angles.add(unit.lower())
    cartesian = {"name", "x", "y", "z"} <= set(roles)
    polar = {"name", "hz", "d"} <= set(roles) and ("v" in roles or "el" in roles)
    if not (cartesian or polar):
        return None
    if len(lengths) > 1 or len(angles) > 1:
        raise FormatError(f"the header mixes units: {', '.join(sorted(lengths | angles))}")
    return tuple(roles), next(iter(lengths), None), next(iter(angles), None)


def sniff_separator(lines: list[str]) -> str | None:
    """The separator that splits the sample lines into the same number (>= 4) of cells."""
    for sep in ("\t", ";", ","):
        counts = {len(split_cells(line, sep)) for line in lines}
        if all(line.count(sep) for line in lines) and min(counts) >= 4 and len(counts) <= 2:
            return sep
    counts = {len(line.split()) for line in lines}
    if lines and min(counts) >= 4:
        return None
    for sep in ("\t", ";", ","):  # too few columns: let the row check say which are missing
        if lines and all(sep in line for line in lines):
            return sep
    raise FormatError("cannot tell the separator: no TAB, ';', ',' or space layout with 4 or more columns",
                      hint="give the layout: --columns name,x,y,z and a profile with separator:")


def sample_lines(tf: TextFile, count: int = 20) -> list[tuple[int, str]]:
    out = []
    for item in data_lines(tf):
        out.append(item)
        if len(out) >= count:
            break
    return out


def stem(path: str) -> str:
    return os.path.splitext(os.path.basename(path))[0]


def csv_layout(tf: TextFile, opts: ImportOptions) -> tuple[Layout, str]:
    """Layout of a generic CSV/TSV: separator, header row (or column map), units."""
    sample = sample_lines(tf)
    if not sample:
        raise FormatError("no points in the file: no data rows", context=tf.path,
                          hint="is the file empty or all comments?")
    sep = SEPARATORS[opts.separator] if opts.separator else sniff_separator([line for _, line in sample])
    first_no, first = sample[0]
    cells = split_cells(first, sep)
    head = None if opts.header == "no" else header_layout(cells)
    if opts.header == "yes" and head is None and opts.columns is None:
        raise FormatError("the header row names no name, x, y, z columns", context=f"{tf.path}:{first_no}",
                          hint="name the columns with --columns name,x,y,z")
    if opts.columns is not None:
        start = first_no + 1 if (head is not None or opts.header == "yes") else first_no
        return Layout(sep, opts.columns, start, "auto"), "column map"
    if head is not None:
        roles, lunit, aunit = head
        shown = ", ".join(r for r in roles if r != "skip")
        return Layout(sep, roles, first_no + 1, "auto", lunit, aunit), f"header row {shown}"
    n = len(cells)
    roles = ("name", "x", "y", "z") + ("skip",) * (n - 4)
    return Layout(sep, roles, first_no, "auto"), f"no header, {n} columns read as name,x,y,z"


def read_csv(tf: TextFile, opts: ImportOptions) -> tuple[Table, str, str]:
    layout, why = csv_layout(tf, opts)
    table, units = read_table(tf, layout, opts, opts.station or stem(tf.path))
    return table, units, why


def read_xyz(tf: TextFile, opts: ImportOptions) -> tuple[Table, str, str]:
    """Metrolog ``name;x;y;z;;;;``: no header, decimal comma when the file uses one."""
    sample = sample_lines(tf, 1)
    start = sample[0][0] if sample else 1
    cols = opts.columns or ("name", "x", "y", "z")
    if sample and header_layout(split_cells(sample[0][1], ";")) is not None:
        start += 1
    layout = Layout(";", cols, start, "auto")
    table, units = read_table(tf, layout, opts, opts.station or stem(tf.path))
    return table, units, "name;x;y;z rows"


def read_spherical(tf, opts: ImportOptions):
    """A delimited file of readings: header with Hz, V|El, D (or --columns name,hz,v,d)."""
    try:
        layout, why = csv_layout(tf, opts)
    except FormatError:
        raise
    if "hz" not in layout.columns:
        if opts.columns is None and "x" not in layout.columns:
            layout = Layout(layout.sep, ("name", "hz", "v", "d"), layout.start, "auto")
            why = "no header, columns read as name,hz,v,d"
        else:
            raise FormatError("spherical readings need Hz, V (or El) and D columns", context=tf.path,
                              hint="name them in the header or with --columns name,hz,v,d")
    if (opts.angles or layout.angles) is None:
        raise InputError("the angle unit of the spherical readings is not stated", context=tf.path,
                         hint=ANGLES_HINT)
    if opts.hz is None:
        raise InputError("the horizontal angle direction is not stated", context=tf.path, hint=HZ_HINT)
    vertical, said = vertical_convention(tf, layout, why, opts.vertical)
    table, units = read_table(tf, layout, opts.merged(vertical=vertical), opts.station or stem(tf.path))
    warn = implausible_vertical(table.xyz, vertical)
    if warn:
        table = replace(table, warnings=table.warnings + (f"{tf.path}: {warn}",))
    return table, units, f"{why}; vertical angle: {vertical} ({said})"
