"""Normalised point tables written by fieldcal: ``name,x,y,z`` in mm.

Names that came from a file are data: a name beginning with ``=``, ``+``, ``-``, ``@``, TAB
or CR gets a leading ``'`` (OWASP CSV injection) so a spreadsheet never runs it as a formula.
The file is written to a temporary file in the same folder, fsynced, then renamed.
"""

from __future__ import annotations

import csv
import io
import os
import tempfile

from fieldcal.errors import InputError

FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")


def safe_cell(text: str) -> str:
    """``text`` with the OWASP prefix when a spreadsheet would read it as a formula."""
    return "'" + text if text.startswith(FORMULA_PREFIXES) else text


def atomic_write(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file in the same folder, fsync and rename."""
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=".fieldcal-", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise InputError(f"cannot write to the folder: {exc.strerror}", context=str(path)) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise InputError(f"cannot write the file: {exc.strerror}", context=str(path)) from None
    try:
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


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
