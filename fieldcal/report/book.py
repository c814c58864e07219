"""The write-only workbook being rendered (docs/report.md): sheets are written out as they
are finished, long tables streamed, and every cell is fed to the content digest exactly as
it is stored."""

from __future__ import annotations

import io
import math
from copy import copy
from dataclasses import replace
from typing import Iterable
from xml.etree.ElementTree import Element, SubElement

from fieldcal.report.contents import CellSink, content_of
from fieldcal.report.layout import CELL, CELL_WRAP, LINE_PT, PLAIN, Print, Styles, lines_needed, page_setup
from fieldcal.report.workbook import MM, Sheet, clean_text, safe_title, with_fmt


class Book:
    """The write-only workbook being rendered, and the content digest of what it writes
    (docs/report.md): every cell goes through :meth:`_emit`, which feeds the digest the
    same line the reader of the saved file computes."""

    def __init__(self, header: dict) -> None:
        from openpyxl import Workbook

        self.wb = Workbook(write_only=True)
        self.styles = Styles(self.wb)
        self.header = header
        self.taken: set[str] = set()
        self.sinks: list = []

    def sheet(self, name: str, pr: Print = Print()) -> Sheet:
        title = safe_title(name, self.taken)
        return Sheet(self.wb.create_sheet(title), title, pr)

    def write(self, sh: Sheet, keep_open: bool = False):
        """Write the composed sheet out (page setup, widths, rows, merges, charts); with
        ``keep_open`` return its row writer, for more rows (:meth:`stream`)."""
        from openpyxl.worksheet.pagebreak import Break


        ws = sh.ws
        self._prepare(ws, sh.col_widths, replace(sh.print, repeat_rows=sh.repeat))
        merges = _distinct_merges(sh.merges)
        for r in sh.breaks:
            ws.row_breaks.append(Break(id=r))
        for chart, anchor in sh.charts:
            ws.add_chart(chart, anchor)
        for img, anchor in sh.images:
            ws.add_image(img, anchor)
        sink = CellSink(sh.name)
        self.sinks.append(sink)
        rows = _Rows(self, ws, sink, merges, in_memory=not keep_open)
        last = max(sh.cells, default=0)
        for r in range(1, last + 1):
            rows.row(r, sh.cells.get(r), sh.heights.get(r))
        sh.cells = {}
        return rows if keep_open else None

    def _prepare(self, ws, widths, pr: Print) -> None:
        from openpyxl.utils import get_column_letter

        for i, w in enumerate(widths, start=1):
            ws.column_dimensions[get_column_letter(i)].width = w
        page_setup(ws, pr, self.header)

    def stream(self, name: str, pr: Print, head, widths, rows, fmts, max_rows: int,
               wrap: Iterable[int] = ()) -> list[str]:
        """A big table streamed straight to the file: ``head(sheet, part)`` writes the rows
        above the data (title, notes, the header row last), ``rows`` yields lists of values.
        When a sheet would pass ``max_rows`` rows the table goes on in "<name> (2)" and so
        on, each with the same head. Columns in ``wrap`` (1-based) wrap their text, and a
        row is made as high as they need. Returns the titles of the sheets written."""
        titles = []
        it = iter(rows)
        wrap = [c for c in wrap if c <= len(fmts)]
        part = 1
        while True:
            sh = self.sheet(name if part == 1 else f"{name} ({part})", pr)
            sh.widths(*widths)
            head(sh, part)
            r = sh.row - 1
            sh.repeat = (r, r)
            out = self.write(sh, keep_open=True)
            st = [with_fmt(CELL_WRAP if c in wrap else CELL, f or MM)
                  for c, f in enumerate(fmts, start=1)]
            full = False
            for values in it:
                r += 1
                lines = 1
                for c in wrap:
                    v = values[c - 1] if c - 1 < len(values) else None
                    if isinstance(v, str) and len(v) > 8:
                        lines = max(lines, lines_needed(v, sh.col_widths[c - 1]))
                row = {}
                for c, v in enumerate(values, start=1):
                    if v is None:
                        continue
                    if isinstance(v, (int, float)) and not isinstance(v, bool):
                        row[c] = (v, "n", st[c - 1]) if math.isfinite(v) else ("n/a", "s", st[c - 1])
                    else:
                        row[c] = (clean_text(v), "s", st[c - 1])
                out.row(r, row, lines * LINE_PT + 3 if lines > 1 else None)
                if r >= max_rows:
                    full = True
                    break
            titles.append(sh.name)
            if not full:
                return titles
            try:  # is there another row at all?
                first = next(it)
            except StopIteration:
                return titles
            it = _chain(first, it)
            part += 1

    def content(self):
        return content_of(self.sinks)


def _distinct_merges(refs) -> list[str]:
    """The merged ranges of a sheet in the order made, leaving out a range inside one kept
    before (what openpyxl's MultiCellRange.add keeps, without its quadratic scan over
    CellRange objects: 160 merges cost a report about 15 % of its rendering)."""
    from openpyxl.utils.cell import range_boundaries

    kept: list[str] = []
    bounds: list[tuple] = []
    for ref in refs:
        c0, r0, c1, r1 = range_boundaries(ref)
        if any(a <= c0 and b <= r0 and c1 <= c and r1 <= d for a, b, c, d in bounds):
            continue
        kept.append(ref)
        bounds.append((c0, r0, c1, r1))
    return kept


def _merge_writer(writer, refs):
    """Replaces a write-only sheet writer's write_merged_cells: the same ``<mergeCells>``
    element (openpyxl.worksheet.merge.MergeCells) from the ranges kept."""

    def write_merged_cells() -> None:
        if refs:
            el = Element("mergeCells", count=str(len(refs)))
            for ref in refs:
                SubElement(el, "mergeCell", ref=ref)
            writer.xf.send(el)

    return write_merged_cells


def _xml_text(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _sheet_data(writer):
    """openpyxl's write-only row loop, taking ready XML: ``<sheetData>`` then each piece sent
    in, ``</sheetData>`` when closed (as WriteOnlyWorksheet._write_rows does)."""
    xf = writer.xf.send(True)
    out = xf._file
    with xf.element("sheetData"):
        try:
            while True:
                out((yield))
        except GeneratorExit:
            pass
    writer.xf.send(None)


class _Rows:
    """Writes one write-only sheet's rows and feeds each cell to the digest sink. With
    openpyxl's own XML writer (et_xmlfile) rows go in as XML text, built here: 5-10 times
    faster than cell objects, which matters at 200,000 rows; with lxml present openpyxl's
    cells are used. Either way a cell is ``<c r s t><v>`` or an inline string, as openpyxl
    writes it, and the digest sees exactly the text stored."""

    def __init__(self, book: Book, ws, sink, merges=(), in_memory: bool = False) -> None:
        from openpyxl.utils import get_column_letter
        from openpyxl.worksheet._writer import WorksheetWriter
        from openpyxl.xml import LXML

        self.book, self.ws, self.sink = book, ws, sink
        self.raw = not LXML
        self.column_letter = get_column_letter
        self.letters: list[str] = [""]
        self._sids: dict[int, tuple] = {}  # id(style) -> (style, its cell-style index)
        if self.raw:
            if in_memory:  # a composed sheet (in memory already): its XML too, zipped by workbook.save
                ws._writer = WorksheetWriter(ws, out=io.BytesIO())
                ws._writer.write_top()
            else:  # a streamed one, however long: openpyxl's temporary file
                ws._get_writer()
            ws._writer.write_merged_cells = _merge_writer(ws._writer, list(merges))
            self.g = _sheet_data(ws._writer)
            next(self.g)
            ws._rows = self.g  # ws.close() (at save) ends sheetData and writes the tail
        else:
            for rng in merges:
                ws.merged_cells.add(rng)

    def _letter(self, c: int) -> str:
        letters = self.letters
        while len(letters) <= c:
            letters.append(self.column_letter(len(letters)))
        return letters[c]

    def row(self, r: int, row: dict | None, height: float | None = None) -> None:
        if not self.raw:
            return self._cells(r, row, height)
        sids = self._sids
        letters = self.letters
        rs = str(r)
        parts = [f'<row r="{rs}" ht="{height:g}" customHeight="1">' if height else f'<row r="{rs}">']
        dig = []  # what the digest reads of each cell, in column order
        for c in sorted(row or ()):
            value, kind, st = row[c]
            ref = (letters[c] if c < len(letters) else self._letter(c)) + rs
            got = sids.get(id(st))  # keyed by identity (the style kept alive with it): cheaper than its hash
            if got is None or got[0] is not st:
                got = sids[id(st)] = (st, self.book.styles.sid(st))
            s_attr = f' s="{got[1]}"' if got[1] else ""
            if value is None or value == "":
                parts.append(f'<c r="{ref}"{s_attr}/>')
            elif kind == "n":
                txt = f"{value:.16g}"  # openpyxl's safe_string
                parts.append(f'<c r="{ref}"{s_attr} t="n"><v>{txt}</v></c>')
                dig.append((ref, c, "n", repr(float(txt))))
            else:
                sp = ' xml:space="preserve"' if value != value.strip() else ""
                parts.append(f'<c r="{ref}"{s_attr} t="inlineStr"><is><t{sp}>{_xml_text(value)}'
                             '</t></is></c>')
                dig.append((ref, c, "s", value))
        parts.append("</row>")
        self.g.send("".join(parts))
        if dig:
            self.sink.add_row(r, dig)

    def _cells(self, r: int, row: dict | None, height: float | None) -> None:
        from openpyxl.cell import WriteOnlyCell
        from openpyxl.compat.strings import safe_string

        ws = self.ws
        if height:
            ws.row_dimensions[r].height = height
        if not row:
            ws.append([])
        else:
            out: list = [None] * max(row)
            array = self.book.styles.array
            for c, (value, kind, st) in row.items():
                cell = WriteOnlyCell(ws)
                if st is not PLAIN:
                    cell._style = copy(array(st))
                if value is not None:
                    cell._value = value
                    cell.data_type = kind  # text stays text, whatever it starts with
                    if kind == "n":
                        self.sink.add(r, c, "n", repr(float(safe_string(value))))
                    elif value != "":
                        self.sink.add(r, c, "s", value)
                out[c - 1] = cell
            ws.append(out)
        if height:
            del ws.row_dimensions[r]  # written: keep memory flat


def _chain(first, rest):
    yield first
    yield from rest
