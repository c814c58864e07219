"""Format auto-detection, with the reason shown to the operator.

Each format scores the head of the file: 3 for a vendor signature (a CAM2 header row, an SA
``//`` AXES header), 2 for a clear layout (``name;x;y;z;;;;`` rows, a ``name,x,y,z`` header,
V-STARS rows), 1 for a layout it could read. The best score wins; a tie at the top stops the import and
asks for --format.
"""

from __future__ import annotations

import os
import re

from fieldcal.errors import FormatError
from fieldcal.io import faro, sa
from fieldcal.io.delimited import header_layout
from fieldcal.io.text import TextFile, is_comment, split_cells

_NUMBER = re.compile(r"\s*[+-]?(?:\d+(?:[.,]\d*)?|[.,]\d+)(?:[eE][+-]?\d+)?\s*")
XLSX_REASON = "Excel workbook: .xlsx zip container"
# A V-STARS bundle CSV states no units; V-STARS writes millimetres unless the project was set up
# otherwise. The assumption is said in the import summary and kept with the import in the store.
VSTARS_ASSUMED = ("units not stated in the file: mm assumed (V-STARS bundles are in mm; --units or units: "
                  "to say otherwise)")
VSTARS_STORE_UNITS = "mm (assumed: a V-STARS bundle states no units)"


def _numeric(cells: list[str]) -> bool:
    return bool(cells) and all(_NUMBER.fullmatch(c) for c in cells)


def _xyz(tf: TextFile, rows: list[str]) -> tuple[int, str]:
    cells = [split_cells(r, ";") for r in rows]
    if not rows or any(len(c) < 4 or not _numeric(c[1:4]) for c in cells):
        return 0, ""
    if all(not "".join(c[4:]).strip() for c in cells):
        return 2, "Metrolog .xyz: name;x;y;z rows" + (" with empty trailing fields" if len(cells[0]) > 4 else "")
    return 1, "semicolon rows name;x;y;z with extra columns"


def _delimited(rows: list[str]) -> dict[str, tuple[int, str]]:
    out: dict[str, tuple[int, str]] = {}
    if not rows:
        return out
    for sep, label in (("\t", "TAB"), (";", "';'"), (",", "','"), (None, "space")):
        cells = split_cells(rows[0], sep)
        if len(cells) < 4 or (sep is not None and any(sep not in r for r in rows)):
            continue
        try:
            head = header_layout(cells)
        except FormatError:
            head = None
        if head is not None:
            roles = head[0]
            kind = "spherical" if "hz" in roles and "x" not in roles else "csv"
            shown = ", ".join(r for r in roles if r != "skip")
            out[kind] = (2, f"{'spherical readings' if kind == 'spherical' else 'CSV'} ({label}): header row {shown}")
            return out
        body = [split_cells(r, sep) for r in rows]
        if sep == "," and all(len(c) == 8 and _numeric(c[1:]) and float(c[7]) == 0 for c in body):
            out["csv"] = (2, "V-STARS bundle CSV: name,X,Y,Z,sX,sY,sZ,0 rows")
            out["vstars"] = out["csv"]
            return out
        if all(len(c) >= 4 and (sep is not None or _numeric(c[1:4])) for c in body):
            out["csv"] = (1, f"delimited ({label}) rows name,x,y,z without a header")
            return out
    return out


def detect(tf: TextFile | None, raw: bytes, path: str) -> tuple[str, str, bool]:
    """(format, reason, vstars) for a file; raises FormatError when none or two fit."""
    if raw[:4] == b"PK\x03\x04" or os.path.splitext(path)[1].lower() in (".xlsx", ".xlsm"):
        return "xlsx", XLSX_REASON, False
    assert tf is not None
    head = tf.text.split("\n", 60)[:60]
    rows = [line for line in head if not is_comment(line)][:20]
    scores: dict[str, tuple[int, str]] = {}
    for name, fn in (("faro", faro.sniff), ("sa", sa.sniff)):
        score = fn(tf, head)
        if score[0]:
            scores[name] = score
    if rows and all(";" in r for r in rows):
        score = _xyz(tf, rows)
        if score[0]:
            scores["xyz"] = score
    delim = _delimited(rows)
    vstars = "vstars" in delim
    delim.pop("vstars", None)
    for name, score in delim.items():
        if name not in scores:
            scores[name] = score
    if not scores:
        raise FormatError("cannot tell the format of the file", context=path,
                          hint="give --format sa|faro|xyz|csv|xlsx|spherical (and --columns for a custom layout)")
    best = max(s for s, _ in scores.values())
    top = [(name, why) for name, (s, why) in scores.items() if s == best]
    if len(top) > 1:
        listed = "; ".join(f"{name} ({why})" for name, why in top)
        raise FormatError(f"the file fits more than one format: {listed}", context=path,
                          hint=f"choose one with --format {'|'.join(n for n, _ in top)}")
    name, why = top[0]
    return name, why, vstars and name == "csv"
