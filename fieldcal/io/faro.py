"""FARO CAM2 exports: the point-feature table and the 4x4 alignment matrix.

Feature export: TAB separated, CRLF, one header row
``Enabled Feature ID x y z i j k Dev From Fit Device Position Probe Device Name``, every cell
space-padded, numbers with thousands separators and a dot decimal (``-2,698.6984``), blank
``i j k`` cells holding a space. ``Device Position N`` is the station. Units are mm by the
format (CAM2 does not state them). A point is named by its feature; when one feature holds
several points (one row per ID) the name is ``FEATURE:ID``.
"""

from __future__ import annotations

import numpy as np

from fieldcal.errors import FormatError
from fieldcal.io.columns import Layout, read_table
from fieldcal.io.delimited import stem
from fieldcal.io.profiles import ImportOptions
from fieldcal.io.text import TextFile, cell_at, data_lines, load, parse_column, split_cells

_ROLES = {"feature": "name", "x": "x", "y": "y", "z": "z", "device position": "station"}
REASON = "FARO CAM2: header row matches"


def separator(line: str) -> str:
    """CAM2 writes TAB-separated exports, and comma-separated ones when asked for CSV."""
    return "\t" if "\t" in line else ","


def _header(line: str) -> list[str]:
    return [c.strip().strip('"').strip().lower() for c in split_cells(line, separator(line))]


def is_header(line: str) -> bool:
    cells = _header(line)
    return {"feature", "x", "y", "z"} <= set(cells) and ("device position" in cells or "id" in cells)


def read_faro(tf: TextFile, opts: ImportOptions):
    first = next(data_lines(tf), None)
    if first is None or not is_header(first[1]):
        raise FormatError("no CAM2 header row (Enabled, Feature, ID, x, y, z, ..., Device Position)",
                          context=f"{tf.path}:{first[0] if first else 1}", hint="is this a FARO CAM2 feature export?")
    cells = _header(first[1])
    sep = separator(first[1])
    roles = tuple(_ROLES.get(c, "skip") for c in cells)
    if opts.station:
        roles = tuple("skip" if r == "station" else r for r in roles)
    # TAB exports group thousands with a comma (-2,698.6984); a comma-separated one cannot
    layout = Layout(sep, roles, first[0] + 1, "thousands" if sep == "\t" else "point")
    table, units = read_table(tf, layout, opts.merged(units=opts.units or "mm"), opts.station or stem(tf.path))
    one_station = len(set(table.stations)) == 1  # (a set of names, not of pairs: 200,000 rows)
    distinct = len(set(table.names)) if one_station else len(set(zip(table.stations, table.names)))
    if one_station:
        table.distinct_names = distinct  # (counted once: the result's count and its rounds use it)
    if "id" in cells and distinct < len(table.names):
        # one feature with several IDs holds several points (FEATURE:ID); the same feature and
        # ID again is the same point measured again: a new round (rounds by repetition)
        k = cells.index("id")
        ids = [split_cells(tf.line(n), sep)[k].strip().strip('"').strip() if k < len(split_cells(tf.line(n), sep))
               else "" for n in table.lines.tolist()]
        per_feature: dict[str, set] = {}   # over all stations, so a point keeps one name
        for name, i in zip(table.names, ids):
            per_feature.setdefault(name, set()).add(i)
        table.names = [f"{name}:{i}" if i and len(per_feature[name]) > 1 else name
                       for name, i in zip(table.names, ids)]
        table.distinct_names = None  # renamed: counted again when needed
    return table, units, REASON if sep == "\t" else REASON + " (comma-separated)"


def sniff(tf: TextFile, head: list[str]) -> tuple[int, str]:
    for line in head[:5]:
        if line.strip():
            if not is_header(line):
                return 0, ""
            return (3, REASON) if separator(line) == "\t" else (3, REASON + " (comma-separated)")
    return 0, ""


def read_alignment_matrix(path: str) -> np.ndarray:
    """The CAM2 device-to-part alignment: (4, 4) float, rotation and translation in mm.

    Four TAB-separated rows; the last must be ``0 0 0 1`` and the rotation orthonormal.
    """
    tf = load(path)
    rows = list(data_lines(tf))
    if len(rows) != 4:
        raise FormatError(f"an alignment matrix has 4 rows, found {len(rows)}", context=tf.path)
    out = np.empty((4, 4))
    for r, (n, line) in enumerate(rows):
        sep = "\t" if "\t" in line else None
        cells = line.split(sep) if sep else line.split()
        if len(cells) != 4:
            raise FormatError(f"an alignment row has 4 numbers, found {len(cells)}", context=f"{tf.path}:{n}")
        out[r] = parse_column(cells, f"row {r + 1}",
                              lambda i, n=n, line=line, sep=sep: f"{tf.path}:{n}:{cell_at(line, sep, i)[0]}",
                              decimal="thousands")
    if not np.allclose(out[3], [0, 0, 0, 1]):
        raise FormatError("the last row of an alignment matrix must be 0 0 0 1", context=f"{tf.path}:{rows[3][0]}")
    rot = out[:3, :3]
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
        raise FormatError("the alignment rotation is not a proper rotation (orthonormal, det +1)", context=tf.path)
    return out
