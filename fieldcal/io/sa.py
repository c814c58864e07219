"""SpatialAnalyzer ASCII exports.

With header comments on, SA writes ``//`` lines: version, ``Points Relative to Coordinate
Frame 'Frames::...'``, ``AXES = CARTESIAN: X,  Y,  Z (mm)`` and the column list, then rows
``Collection,  Group,  Point,  X,  Y,  Z`` (comma + two spaces, or spaces). The units come
from the AXES line; without header comments the file states none and the import asks.

Cylindrical axes are ``R, Theta, Z`` (Theta counter-clockwise from +X); spherical axes are
``Theta, Phi, R`` in any order, Theta the azimuth counter-clockwise from +X and Phi the polar
angle from +Z. The angle unit is the second unit on the AXES line, ``(mm, deg)``.
"""

from __future__ import annotations

import re

from fieldcal.errors import FormatError
from fieldcal.io.columns import Layout, read_table
from fieldcal.io.delimited import stem
from fieldcal.io.profiles import ImportOptions, angle_factor, unit_factor
from fieldcal.io.spherical import ANGLES_HINT, cylindrical_to_xyz
from fieldcal.io.text import TextFile, data_lines, is_comment, iter_lines

_AXES = re.compile(r"AXES\s*=\s*(\w+)\s*:\s*(.*?)\s*\(([^)]*)\)\s*$", re.I)
_FRAME = re.compile(r"Coordinate Frame\s+'([^']*)'", re.I)
_ROLE = {"collection": "skip", "group": "skip", "point": "name", "target": "name", "x": "x", "y": "y",
         "z": "z", "time stamp": "time", "timestamp": "time", "comment": "comment", "comments": "comment"}
_NAME_ROLES = ("Collection", "Group", "Point")


def header(tf: TextFile) -> dict:
    """The ``//`` header: version, frame, axes system, axis names, units, column names, line."""
    info: dict = {"frame": "", "system": "", "axes": [], "units": [], "columns": None, "end": 1}
    for n, line in enumerate(iter_lines(tf.text), 1):
        s = line.strip()
        if not s:
            continue
        if not s.startswith("//"):
            info["end"] = n
            break
        body = s[2:].strip()
        if "SpatialAnalyzer" in body:
            info["version"] = body
        if m := _FRAME.search(body):
            info["frame"] = m.group(1)
        elif m := _AXES.search(body):
            info["system"] = m.group(1).upper()
            info["axes"] = [a.strip() for a in re.split(r",|\s+", m.group(2)) if a.strip()]
            info["units"] = [u.strip() for u in m.group(3).split(",") if u.strip()]
        elif re.match(r"(Collection|Group|Point)\b", body, re.I):
            info["columns"] = [c.strip() for c in (body.split(",") if "," in body else body.split())]
    return info


def _roles(columns: list[str], system: str) -> tuple[str, ...]:
    roles = []
    for col in columns:
        key = col.strip().lower()
        if system == "CYLINDRICAL":
            role = {"r": "x", "theta": "y", "z": "z"}.get(key)
        elif system == "SPHERICAL":
            role = {"theta": "hz", "phi": "v", "r": "d"}.get(key)
        else:
            role = None
        roles.append(role or _ROLE.get(key, "skip"))
    return tuple(roles)


def _splitter(roles: tuple[str, ...], comma: bool):
    if comma:
        return None
    lead = 0
    while lead < len(roles) and roles[lead] in ("name", "skip") and lead < 3:
        lead += 1

    def split(line: str) -> list[str]:
        tokens = line.split()
        extra = len(tokens) - len(roles)
        if extra <= 0:
            return tokens
        if lead == 1:
            return [" ".join(tokens[: extra + 1])] + tokens[extra + 1:]
        if roles[-1] == "comment":
            return tokens[: len(roles) - 1] + [" ".join(tokens[len(roles) - 1:])]
        raise FormatError(f"names with spaces in a space-separated export are ambiguous: {line.strip()!r}",
                          hint="export from SpatialAnalyzer with comma separators")
    return split


def read_sa(tf: TextFile, opts: ImportOptions):
    info = header(tf)
    first = next(data_lines(tf), None)
    if first is None:
        raise FormatError("no data rows in the export", context=tf.path)
    comma = "," in first[1]
    cells = first[1].split(",") if comma else first[1].split()
    system = info["system"] or "CARTESIAN"
    if opts.columns is not None:
        roles = opts.columns
    elif info["columns"]:
        roles = _roles(info["columns"], system)
    else:  # no header comments: leading text cells are Collection/Group/Point, then X Y Z
        lead = 0
        while lead < min(3, len(cells) - 3) and not re.fullmatch(r"\s*[+-]?[\d.]+(?:[eE][+-]?\d+)?\s*", cells[lead]):
            lead += 1
        roles = ("skip",) * (lead - 1) + ("name", "x", "y", "z") + ("skip",) * (len(cells) - lead - 3)
        info["columns"] = list(_NAME_ROLES[3 - lead:]) + ["X", "Y", "Z"]
    units = info["units"][0] if info["units"] else None
    angles = info["units"][1] if len(info["units"]) > 1 else None
    if system in ("CYLINDRICAL", "SPHERICAL") and angles is None and opts.angles is None:
        raise FormatError(f"the {system.lower()} AXES line states no angle unit", context=tf.path, hint=ANGLES_HINT)
    layout = Layout("," if comma else None, roles, first[0], "auto", units, angles, _splitter(roles, comma))
    station = opts.station or info["frame"] or stem(tf.path)
    sopts = opts.merged(hz="ccw", vertical="zenith") if system == "SPHERICAL" else opts
    table, used = read_table(tf, layout, sopts, station)
    if system == "CYLINDRICAL":
        k = angle_factor(opts.angles or angles)
        f = unit_factor(used)
        table.xyz = cylindrical_to_xyz(table.xyz[:, 0], table.xyz[:, 1] / f * k, table.xyz[:, 2])
    table.frame = info["frame"]
    why = "SpatialAnalyzer: '//' header with AXES line" if info["system"] else \
        f"SpatialAnalyzer layout without header comments ({', '.join(info['columns'])})"
    return table, used, why


def sniff(tf: TextFile, head: list[str]) -> tuple[int, str]:
    """Score 3 for an SA header, 1 for header-less rows separated by comma + two spaces."""
    for line in head[:12]:
        if line.startswith("//") and ("SpatialAnalyzer" in line or _AXES.search(line)):
            return 3, "SpatialAnalyzer: '//' header with AXES line"
    rows = [line for line in head if not is_comment(line)][:10]
    if rows and all(",  " in line for line in rows):
        return 1, "SpatialAnalyzer: rows separated by comma + two spaces"
    return 0, ""

