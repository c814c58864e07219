"""The report workbook: cell writing rules, styles, rendering and the atomic save.

Rules every sheet follows (quality.md, "Formula injection"):

- numbers are numeric cells with a number format (``MM`` for lengths); a non-finite number
  is written as the text ``"n/a"`` (Excel and Calc cannot hold NaN);
- every text is a string cell, whatever it starts with: a point named ``=HYPERLINK(...)``
  stays text; control characters openpyxl cannot store are shown as ``\\xNN``.

``render(data, branding, signatures)`` builds the Workbook; ``save(wb, path)`` writes it to a
temp file in the same folder, fsyncs it and renames it over ``path``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable

MM = '0.0000" mm"'
MM_COORD = '0.000" mm"'
INT = "0"
MAX_TEXT = 32767

_FONT = {}


def _illegal():
    from openpyxl.cell.cell import ILLEGAL_CHARACTERS_RE

    return ILLEGAL_CHARACTERS_RE


def clean_text(value: Any) -> str:
    """A text as it may sit in a string cell."""
    s = str(value)
    rx = _illegal()
    if rx.search(s):
        s = rx.sub(lambda m: f"\\x{ord(m.group()):02x}", s)
    if len(s) > MAX_TEXT:
        s = s[:MAX_TEXT - 40] + f" ... [{len(s) - MAX_TEXT + 40} characters cut]"
    return s


class Sheet:
    """A worksheet with a write cursor. ``row`` is the next free row."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.row = 1

    def text(self, r: int, c: int, value: Any, bold: bool = False):
        cell = self.ws.cell(row=r, column=c)
        if value is None:
            return cell
        cell.value = clean_text(value)
        cell.data_type = "s"  # never a formula, whatever the text starts with
        if bold:
            cell.font = _bold()
        return cell

    def num(self, r: int, c: int, value: Any, fmt: str = MM):
        if value is None:
            return self.ws.cell(row=r, column=c)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return self.text(r, c, value)
        if not math.isfinite(value):
            return self.text(r, c, "n/a")
        cell = self.ws.cell(row=r, column=c, value=value)
        cell.number_format = fmt
        return cell

    def put(self, r: int, c: int, value: Any, fmt: str = MM):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return self.num(r, c, value, fmt)
        return self.text(r, c, value)

    def line(self, values: Iterable[Any], fmts: Iterable[str] | None = None,
             bold: bool = False) -> int:
        """Write one row at the cursor (numbers numeric, the rest text); returns its row."""
        r = self.row
        fmts = list(fmts) if fmts is not None else []
        for c, v in enumerate(values, start=1):
            fmt = fmts[c - 1] if c - 1 < len(fmts) and fmts[c - 1] else MM
            cell = self.put(r, c, v, fmt)
            if bold and v is not None:
                cell.font = _bold()
        self.row += 1
        return r

    def header(self, values: Iterable[Any]) -> int:
        r = self.line(values, bold=True)
        fill = _fill()
        for c in range(1, len(list(values)) + 1):
            self.ws.cell(row=r, column=c).fill = fill
        return r

    def title(self, text: str) -> None:
        self.text(self.row, 1, text).font = _bold(14)
        self.row += 2

    def caption(self, text: str) -> None:
        self.text(self.row, 1, text, bold=True)
        self.row += 1

    def note(self, text: str) -> None:
        self.text(self.row, 1, text)
        self.row += 1

    def skip(self, n: int = 1) -> None:
        self.row += n

    def widths(self, *w: float) -> None:
        from openpyxl.utils import get_column_letter

        for i, x in enumerate(w, start=1):
            self.ws.column_dimensions[get_column_letter(i)].width = x


def _bold(size: int | None = None):
    key = ("b", size)
    if key not in _FONT:
        from openpyxl.styles import Font

        _FONT[key] = Font(bold=True, size=size) if size else Font(bold=True)
    return _FONT[key]


def _fill():
    if "fill" not in _FONT:
        from openpyxl.styles import PatternFill

        _FONT["fill"] = PatternFill("solid", fgColor="DDE4EE")
    return _FONT["fill"]


def safe_title(name: str, taken: set[str]) -> str:
    """A valid, unique sheet title (31 characters, none of []:*?/\\)."""
    t = "".join("-" if ch in '[]:*?/\\' else ch for ch in clean_text(name)).strip("'") or "Sheet"
    t = t[:31]
    base, k = t, 2
    while t.lower() in {x.lower() for x in taken}:
        suffix = f" ({k})"
        t = base[:31 - len(suffix)] + suffix
        k += 1
    taken.add(t)
    return t


def render(data, branding, signatures: list[dict] | None = None):
    """The report Workbook for ``data`` (ReportData), sheets in the order of issue 5."""
    from openpyxl import Workbook

    from fieldcal.report import records, sheets

    wb = Workbook()
    taken: set[str] = set()
    fresh = [wb.active]

    def new(name: str) -> Sheet:
        ws = fresh.pop() if fresh else wb.create_sheet()
        ws.title = safe_title(name, taken)
        return Sheet(ws)

    sheets.summary(new("Summary"), data, branding)
    for name, title in sheets.field_sheets(data):
        sheets.field_sheet(new(title), data, name)
    sheets.consistency(new("Consistency"), data)
    if any(s.kind == "selfcal" for s in data.steps):
        sheets.selfcal(new("Self-calibration"), data)
    records.fits(new("Fits"), data)
    records.observations(new("Observations"), data)
    records.audit(new("Audit"), data)
    records.signature(new("Signature"), data, signatures or [])
    for ws in wb.worksheets:  # printable: landscape, every column on the page width
        ws.page_setup.orientation = "landscape"
        ws.page_setup.paperSize = ws.PAPERSIZE_A4
        ws.sheet_properties.pageSetUpPr.fitToPage = True
        ws.page_setup.fitToWidth = 1
        ws.page_setup.fitToHeight = 0
    props = wb.properties
    props.creator = f"fieldcal {data.tool_version}"
    props.title = clean_text(f"fieldcal report {data.report_id} ({data.campaign})")
    props.identifier = data.report_id
    return wb


def save(wb, path) -> Path:
    """Write ``wb`` to ``path`` atomically: temp file in the same folder, fsync, rename.

    The workbook is zipped in memory first: zipped straight into the temp file, a full disk
    would leave openpyxl's half-written zip to fail again, noisily, when it is collected."""
    import io

    from fieldcal.fileio import atomic_write

    buf = io.BytesIO()
    wb.save(buf)
    return atomic_write(path, buf.getvalue())

