"""The report workbook: cell writing rules, styles and the atomic save.

Rules every sheet follows (docs/report.md; names from files are data, never formulas):

- numbers are numeric cells with a number format (``MM`` for lengths); a non-finite number
  is written as the text ``"n/a"`` (Excel and Calc cannot hold NaN);
- every text is a string cell, whatever it starts with: a point named ``=HYPERLINK(...)``
  stays text; control characters openpyxl cannot store are shown as ``\\xNN``.

``compose.render(data, branding, signatures)`` builds the workbook from the sheet modules
(write-only: sheets are written out as they are finished, big ones streamed) and its content
digest as it writes; ``save(book, path)`` writes it to a temp file in the same folder, fsyncs it and renames it
over ``path``. How it prints: layout.py and docs/report.md.
"""

from __future__ import annotations

import datetime
import io
import math
import time
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import Any, Iterable

from fieldcal.fileio import atomic_write
from fieldcal.report.layout import (
    BOLD,
    CAPTION,
    CELL,
    HEAD,
    LABEL,
    LINE_PT,
    PAGE_HEIGHT_PT,
    PAGE_WIDTH,
    PLAIN,
    ROW_PT,
    TITLE,
    WRAP,
    Print,
    Style,
    lines_needed,
    outcome_fill,
)

MM = '0.0000" mm"'
MM_COORD = '0.000" mm"'
INT = "0"
MAX_TEXT = 32767
MAX_SHEET_ROWS = 1_048_576  # rows of an Excel sheet; longer tables go on in more sheets


_ILLEGAL: list = []


def _illegal():
    """openpyxl's pattern of the characters a cell cannot hold (imported once, on first use)."""
    if not _ILLEGAL:
        from openpyxl.cell.cell import ILLEGAL_CHARACTERS_RE

        _ILLEGAL.append(ILLEGAL_CHARACTERS_RE)
    return _ILLEGAL[0]


def clean_text(value: Any) -> str:
    """A text as it may sit in a string cell."""
    s = str(value)
    if "\r" in s:  # XML readers turn a stored CR into LF: show it, as other controls
        s = s.replace("\r", "\\x0d")
    rx = _illegal()
    if rx.search(s):
        s = rx.sub(lambda m: f"\\x{ord(m.group()):02x}", s)
    if len(s) > MAX_TEXT:
        s = s[:MAX_TEXT - 40] + f" ... [{len(s) - MAX_TEXT + 40} characters cut]"
    return s


class Sheet:
    """A sheet being composed: cells by (row, column), written out in row order by
    :class:`Book` (openpyxl write-only, so a finished sheet holds no memory).

    ``row`` is the write cursor (the next free row). Every helper writes numbers as numeric
    cells with a number format and texts as string cells (never formulas)."""

    def __init__(self, ws, title: str, pr: Print) -> None:
        self.ws, self.name, self.print = ws, title, pr
        self.cells: dict[int, dict[int, tuple]] = {}
        self.row = 1
        self.col_widths: list[float] = []
        self.heights: dict[int, float] = {}
        self.merges: list[str] = []
        self.breaks: list[int] = []
        self.charts: list[tuple] = []
        self.images: list[tuple] = []
        self.repeat: tuple[int, int] | None = pr.repeat_rows

    # -- single cells ------------------------------------------------------------------
    def set(self, r: int, c: int, value: Any, style: Style = PLAIN, fmt: str = MM) -> None:
        """Write ``value`` at (r, c): a number numeric with ``fmt``, anything else text."""
        if value is None:
            if style is not PLAIN:
                self.cells.setdefault(r, {})[c] = (None, "s", style)
            return
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                self.cells.setdefault(r, {})[c] = ("n/a", "s", style)
            else:
                self.cells.setdefault(r, {})[c] = (value, "n", with_fmt(style, fmt))
            return
        self.cells.setdefault(r, {})[c] = (clean_text(value), "s", style)

    def text(self, r: int, c: int, value: Any, bold: bool = False, style: Style | None = None):
        self.set(r, c, None if value is None else str(value), style or (BOLD if bold else PLAIN))

    def num(self, r: int, c: int, value: Any, fmt: str = MM, style: Style = PLAIN):
        self.set(r, c, value, style, fmt)

    put = num

    # -- rows at the cursor ------------------------------------------------------------
    def line(self, values: Iterable[Any], fmts: Iterable[str] | None = None,
             bold: bool = False, outcome: str | None = None, style: Style | None = None,
             wrap: Iterable[int] = ()) -> int:
        """One table row at the cursor (bordered cells); ``outcome`` fail/warn colours the
        row; columns in ``wrap`` (1-based) wrap their text. Returns the row."""
        r = self.row
        fmts = list(fmts) if fmts is not None else []
        base = style or CELL
        if bold:
            base = replace(base, bold=True)
        fill = outcome_fill(outcome)
        if fill:
            base = replace(base, fill=fill)
        wrapped = replace(base, wrap=True)
        wrap = set(wrap)
        values = list(values)
        for c, v in enumerate(values, start=1):
            fmt = fmts[c - 1] if c - 1 < len(fmts) and fmts[c - 1] else MM
            self.set(r, c, v, wrapped if c in wrap else base, fmt)
        self.fit_height(r, values, wrap)
        self.row += 1
        return r

    def tline(self, values: Iterable[Any], spans: Iterable[tuple[int, int]],
              fmts: Iterable[str | None] | None = None, outcome: str | None = None,
              style: Style | None = None) -> int:
        """One table row whose cells span columns (first, last), merged; texts wrap and
        the row is as high as its longest text needs. ``outcome`` fail/warn colours it."""
        from openpyxl.utils import get_column_letter

        r = self.row
        base = style or CELL
        fill = outcome_fill(outcome)
        if fill:
            base = replace(base, fill=fill)
        wrapped = replace(base, wrap=True)
        fmts = list(fmts or [])
        lines = 1
        for i, (v, (a, b)) in enumerate(zip(values, spans)):
            fmt = fmts[i] if i < len(fmts) and fmts[i] else MM
            is_text = not (isinstance(v, (int, float)) and not isinstance(v, bool))
            self.set(r, a, v, wrapped if is_text else base, fmt)
            for c in range(a + 1, b + 1):
                self.set(r, c, None, base)
            if b > a:
                self.merges.append(f"{get_column_letter(a)}{r}:{get_column_letter(b)}{r}")
            if is_text and v is not None:
                lines = max(lines, lines_needed(str(v), self.span_width(a, b),
                                                12 if style is HEAD else None))
        if lines > 1 or style is HEAD:
            self.heights[r] = lines * LINE_PT + 3
        self.row += 1
        return r

    def theader(self, values: Iterable[Any], spans: Iterable[tuple[int, int]]) -> int:
        """A header row of a spanned table (see :meth:`tline`)."""
        return self.tline(values, spans, style=HEAD)

    def header(self, values: Iterable[Any]) -> int:
        """A table header row (bold, shaded, wrapped); printed again on every page when
        it is the sheet's repeated header."""
        r = self.row
        values = list(values)
        for c, v in enumerate(values, start=1):
            self.set(r, c, v, HEAD)
        self.fit_height(r, values, range(1, len(values) + 1), size=12)
        self.row += 1
        return r

    def fit_height(self, r: int, values, wrap, size: float | None = None) -> None:
        """Make row r as high as its wrapped texts need (Calc does not size rows of an
        xlsx that openpyxl streamed)."""
        n = 1
        for c in wrap:
            v = values[c - 1] if c - 1 < len(values) else None
            if isinstance(v, str) and v:
                n = max(n, lines_needed(v, self.span_width(c, c), size))
        if n > 1:
            self.heights[r] = max(self.heights.get(r, 0), n * LINE_PT + 3)

    def kv(self, label: str, value: Any, fmt: str = MM, style: Style = PLAIN) -> int:
        """A label (bold, column A) and its value (column B on; long texts wrap across)."""
        r = self.row
        self._kv_at(r, 1, max(len(self.col_widths), 2), label, value, fmt, style)
        self.row += 1
        return r

    def kv2(self, left: tuple, right: tuple | None, split: int) -> int:
        """Two label/value pairs side by side: (label, value[, fmt]) in columns 1..split-1
        and split..last (the identity block of a cover page)."""
        r = self.row
        self._kv_at(r, 1, split - 1, *left)
        if right is not None:
            self._kv_at(r, split, max(len(self.col_widths), split + 1), *right)
        self.row += 1
        return r

    def _kv_at(self, r: int, c: int, last: int, label: str, value: Any, fmt: str = MM,
               style: Style = PLAIN) -> None:
        from openpyxl.utils import get_column_letter

        self.set(r, c, label, LABEL)
        if isinstance(value, str):
            self.para_at(r, c + 1, value, style, last=last)
        else:
            self.set(r, c + 1, value, replace(style, align="left"), fmt)
            if last > c + 1:
                self.merges.append(f"{get_column_letter(c + 1)}{r}:{get_column_letter(last)}{r}")
        n = lines_needed(label, self.span_width(c, c))
        if n > 1:
            self.heights[r] = max(self.heights.get(r, 0), n * LINE_PT + 3)

    def title(self, text: str) -> None:
        self.para_at(self.row, 1, text, TITLE, line_pt=20)
        self.row += 2

    def caption(self, text: str, keep: int = 6) -> None:
        """A table's heading: says what the numbers are (and the table number). Starts a
        new page when the heading and ``keep`` lines after it would not fit on this one."""
        need = (lines_needed(text, self.span_width(1), 12) * 17 + 3) + keep * LINE_PT
        if self.used_pt() + need > PAGE_HEIGHT_PT[self.print.orientation]:
            self.page_break()
        self.para_at(self.row, 1, text, CAPTION, line_pt=17)
        self.row += 1

    def used_pt(self) -> float:
        """Estimated height already filled on the current printed page, in points."""
        start = (self.breaks[-1] + 1) if self.breaks else 1
        cap = PAGE_HEIGHT_PT[self.print.orientation]
        used = 0.0
        for r in range(start, self.row):  # Calc breaks a full page before the row that overflows
            h = self.heights.get(r, ROW_PT)
            used = h if used + h > cap else used + h
        return used

    def note(self, text: str) -> None:
        self.para_at(self.row, 1, text, WRAP)
        self.row += 1

    def para_at(self, r: int, c: int, text: str, style: Style = WRAP, line_pt: float = LINE_PT,
                last: int | None = None) -> None:
        """``text`` wrapped in columns c..last (default: the last column) of row r, merged,
        with a row height for its lines (Calc does not size merged cells)."""
        last = last or max(len(self.col_widths), c)
        style = replace(style, wrap=True)
        self.set(r, c, text, style)
        if last > c:
            from openpyxl.utils import get_column_letter

            self.merges.append(f"{get_column_letter(c)}{r}:{get_column_letter(last)}{r}")
        n = lines_needed(text, self.span_width(c, last), style.size)
        if n > 1 or line_pt != LINE_PT:
            self.heights[r] = max(self.heights.get(r, 0), n * line_pt + 3)

    def span_width(self, c: int, last: int | None = None) -> float:
        w = self.col_widths or [10.0]
        last = last or len(w)
        return sum(w[c - 1:last]) or 10.0

    def skip(self, n: int = 1) -> None:
        self.row += n

    def page_break(self) -> None:
        """Start a new printed page at the cursor."""
        if self.row > 1:
            self.breaks.append(self.row - 1)

    def widths(self, *w: float) -> None:
        """Column widths; set them first (notes and captions wrap across them). Their sum
        must fit the page: wider sets are scaled down to layout.PAGE_WIDTH."""
        budget = PAGE_WIDTH[self.print.orientation]
        k = min(1.0, budget / sum(w)) if w else 1.0
        self.col_widths = [round(x * k, 2) for x in w]

    def chart(self, chart, rows: int) -> None:
        """A chart at the cursor, ``rows`` rows high, kept on one page."""
        self.charts.append((chart, f"A{self.row}"))
        self.row += rows


_FMT_CACHE: dict = {}


def with_fmt(style: Style, fmt: str) -> Style:
    key = (style, fmt)
    got = _FMT_CACHE.get(key)
    if got is None:
        got = _FMT_CACHE[key] = replace(style, fmt=fmt)
    return got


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


def save(book, path) -> Path:
    """Write the rendered ``book`` (or an openpyxl Workbook) to ``path`` atomically: temp
    file in the same folder, fsync, rename.

    The workbook is zipped in memory first: zipped straight into the temp file, a full disk
    would leave openpyxl's half-written zip to fail again, noisily, when it is collected."""


    buf = io.BytesIO()
    wb = getattr(book, "wb", book)
    if wb.write_only:
        _save_write_only(wb, buf)
    else:
        wb.save(buf)
    return atomic_write(path, buf.getvalue())


def _save_write_only(wb, buf) -> None:
    """openpyxl's save_workbook, zipping the sheets whose XML was written to memory
    (book._Rows) from there: the same zip members as from openpyxl's temporary files,
    without creating, reading back and removing one per sheet (docs/performance.md)."""
    # lazy import: openpyxl, as everywhere in the report (loaded once per batch worker)
    from openpyxl.drawing.spreadsheet_drawing import SpreadsheetDrawing
    from openpyxl.writer.excel import ExcelWriter

    archive = zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, allowZip64=True)
    wb.properties.modified = datetime.datetime.now(tz=datetime.UTC).replace(tzinfo=None)
    writer = ExcelWriter(wb, archive)
    on_disk = writer.write_worksheet

    def write_worksheet(ws) -> None:
        out = getattr(getattr(ws, "_writer", None), "out", None)
        if not isinstance(out, io.BytesIO):
            return on_disk(ws)
        ws._drawing = SpreadsheetDrawing()  # as ExcelWriter.write_worksheet does
        ws._drawing.charts = ws._charts
        ws._drawing.images = ws._images
        if not ws.closed:
            ws.close()
        ws._rels = ws._writer._rels
        info = zipfile.ZipInfo(ws.path[1:], time.localtime()[:6])  # what ZipInfo.from_file makes
        info.external_attr = 0o100600 << 16  # of a temporary file: a regular file, rw-------
        info.compress_type = zipfile.ZIP_DEFLATED
        archive.writestr(info, out.getvalue())
        writer.manifest.append(ws)

    writer.write_worksheet = write_worksheet
    writer.save()

