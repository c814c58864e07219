"""Normalised point tables written by fieldcal: ``name,x,y,z`` in mm.

Names that came from a file are data: a name beginning with ``=``, ``+``, ``-``, ``@``, TAB
or CR gets a leading ``'`` (OWASP CSV injection) so a spreadsheet never runs it as a formula.
The file is written to a temporary file in the same folder, fsynced, then renamed.
"""

from __future__ import annotations

import csv
import io


FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")


def safe_cell(text: str) -> str:
    """``text`` with the OWASP prefix when a spreadsheet would read it as a formula."""
    return "'" + text if text.startswith(FORMULA_PREFIXES) else text


def atomic_write(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file in the same folder, fsync and rename."""
    from fieldcal.fileio import atomic_write as _write

    _write(path, data)


def points_csv(names, xyz_mm, rounds=None, stations=None) -> str:
    """CSV text ``name,x,y,z`` (plus ``station,round`` when given), mm, full precision."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    extra = ["station", "round"] if rounds is not None else []
    w.writerow(["name", "x", "y", "z"] + extra)
    for i, name in enumerate(names):
        row = [safe_cell(name)] + [repr(float(v)) for v in xyz_mm[i]]
        if rounds is not None:
            row += [safe_cell(stations[i]), int(rounds[i])]
        w.writerow(row)
    return buf.getvalue()


def write_points_csv(path: str, names, xyz_mm, rounds=None, stations=None) -> None:
    atomic_write(path, points_csv(names, xyz_mm, rounds, stations).encode("utf-8"))
