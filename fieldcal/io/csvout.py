"""Normalised point tables written by fieldcal: ``name,x,y,z`` in mm.

Names that came from a file are data: a name beginning with ``=``, ``+``, ``-``, ``@``, TAB
or CR gets a leading ``'`` (OWASP CSV injection) so a spreadsheet never runs it as a formula.
The file is written to a temporary file in the same folder, fsynced, then renamed.
"""

from __future__ import annotations

import csv
import io

import numpy as np

from fieldcal.fileio import atomic_write

FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")


def safe_cell(text: str) -> str:
    """``text`` with the OWASP prefix when a spreadsheet would read it as a formula."""
    return "'" + text if text.startswith(FORMULA_PREFIXES) else text


def _text_column(cells) -> list[str]:
    """Text cells as CSV fields: OWASP prefix where needed, quoted by the csv rules where they
    hold a separator, quote or line end. Checked on the joined column first, so a plain
    column (the usual case) costs no per-cell work."""
    cells = list(cells)
    joined = "\n" + "\n".join(cells)
    plain = (not any(c in joined for c in ',"\r\t') and joined.count("\n") == len(cells)
             and not any("\n" + p in joined for p in FORMULA_PREFIXES[:4]))
    if plain:
        return cells
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    out = []
    for c in cells:
        if not c:
            out.append("")  # as the csv module writes an empty field in a row of several
            continue
        buf.seek(0)
        buf.truncate()
        w.writerow([safe_cell(c)])
        out.append(buf.getvalue()[:-1])
    return out


def points_csv(names, xyz_mm, rounds=None, stations=None) -> str:
    """CSV text ``name,x,y,z`` (plus ``station,round`` when given), mm, full precision
    (``repr`` of each double: the shortest text that reads back to the same value).

    Built a column at a time from Python floats (not a row list of numpy scalars): the writer
    of a 200,000-row import costs about as much as the csv module's own loop."""

    cols = [_text_column(names)]
    cols += [list(map(repr, c)) for c in np.asarray(xyz_mm, dtype=float).reshape(-1, 3).T.tolist()]
    head = "name,x,y,z"
    if rounds is not None:
        cols += [_text_column(stations), list(map(str, np.asarray(rounds, dtype=np.int64).tolist()))]
        head += ",station,round"
    if not cols[0]:
        return head + "\n"
    return head + "\n" + "\n".join(map(",".join, zip(*cols))) + "\n"


def write_points_csv(path: str, names, xyz_mm, rounds=None, stations=None) -> None:
    atomic_write(path, points_csv(names, xyz_mm, rounds, stations).encode("utf-8"))
