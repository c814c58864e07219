"""Plain point tables: ``name,x,y,z`` CSV in mm, with or without a header row.

This is the reader ``fieldcal fit`` uses for plain tables. Real tracker formats plug in
through :mod:`fieldcal.io` importers.
"""

from __future__ import annotations

import csv
import io
import math
import os

from fieldcal.errors import FormatError, InputError

HEADER_NAMES = {"name", "point", "id", "label", "target"}
COMMENT_PREFIXES = ("//", "#", ";", "%")


def _number(text: str, path: str, line: int, col: int, axis: str) -> float:
    try:
        value = float(text.strip())
    except ValueError:
        raise FormatError(
            f"expected a number for '{axis}', found {text.strip()!r}",
            context=f"{path}:{line}:{col}",
        ) from None
    if not math.isfinite(value):
        raise FormatError(f"expected a finite number for '{axis}', found {text.strip()!r}", context=f"{path}:{line}:{col}")
    return value


def load_point_table(path: str, default_units: str = "mm"):
    """Read ``name,x,y,z`` rows (mm) into a PointSet; extra columns are ignored.

    Errors name the file, line and column. Nothing is returned unless every row parses.
    """
    from fieldcal.points import PointSet

    if default_units != "mm":
        raise InputError(f"plain point tables are read in mm, not {default_units!r}")
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise InputError("file not found", context=path) from None
    except IsADirectoryError:
        raise InputError("is a folder, expected a point table file", context=path) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", context=path) from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    names: list[str] = []
    xyz: list[tuple[float, float, float]] = []
    where: dict[str, int] = {}
    header_seen = False
    for lineno, row in _rows(text):
        cells = [c.strip() for c in row]
        while cells and cells[-1] == "":
            cells.pop()
        if not cells:
            continue
        if not header_seen and not names and cells[0].lower() in HEADER_NAMES:
            header_seen = True
            continue
        if len(cells) < 4:
            raise FormatError(
                f"expected 4 columns name,x,y,z, found {len(cells)}", context=f"{path}:{lineno}"
            )
        name = cells[0]
        if not name:
            raise FormatError("empty point name", context=f"{path}:{lineno}:1")
        if name in where:
            raise FormatError(
                f"point {name!r} appears twice (first on line {where[name]})",
                context=f"{path}:{lineno}:1",
                hint="a plain point table holds one round; give rounds as separate files",
            )
        coords = tuple(_number(cells[i], path, lineno, i + 1, "xyz"[i - 1]) for i in (1, 2, 3))
        where[name] = lineno
        names.append(name)
        xyz.append(coords)  # type: ignore[arg-type]
    if not names:
        raise FormatError("no points in the file", context=path, hint="expected rows of name,x,y,z in mm")
    return PointSet(tuple(names), xyz, frame=os.path.basename(path), source=path)


def _rows(text: str):
    """(line number, cells) for non-comment lines; the delimiter is sniffed per file."""
    lines = text.splitlines()
    sample = next((ln for ln in lines if ln.strip() and not ln.lstrip().startswith(COMMENT_PREFIXES)), "")
    delim = "\t" if "\t" in sample else ";" if ";" in sample and "," not in sample else ","
    for lineno, line in enumerate(lines, start=1):
        if not line.strip() or line.lstrip().startswith(COMMENT_PREFIXES):
            continue
        yield lineno, next(csv.reader(io.StringIO(line), delimiter=delim, skipinitialspace=True))
