"""How the report prints (docs/report.md): styles, page setup, header and footer.

Every sheet is printed on A4 at (nearly) full size: the column widths of a sheet add up to
at most the page width (``PAGE_WIDTH``, in Excel's character units), long texts wrap,
tables repeat their header rows on every page, and "fit to one page wide" only catches a
small overshoot. Failed and warned rows carry a fill colour *and* the outcome in words.

Styles are made once per workbook as prototype cells; cells copy their style array (the
way openpyxl copies styles itself), which keeps 200,000-row sheets fast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# usable width of A4 with 1.3 cm side margins, in Excel column-width units (Calibri 11);
# checked by rendering with LibreOffice (tests/test_report_print.py)
PAGE_WIDTH = {"landscape": 137.0, "portrait": 92.0}
LINE_PT = 15.0          # height of one line of 11 pt text
ROW_PT = 12.8           # height Calc gives a one-line row
# printable height of A4 between the top and bottom margins (0.75 in), in points, divided
# by 0.85: the row-height estimates run about 15 % tall (measured with Calc)
PAGE_HEIGHT_PT = {"landscape": 487.0 / 0.85, "portrait": 734.0 / 0.85}
CHARS_PER_UNIT = 1.2    # characters of ordinary text per column-width unit

FILLS = {"fail": "F4B6B6", "error": "F4B6B6", "warn": "FBE3A6", "incomplete": "E0E0E0",
         "pending": "E0E0E0", "head": "DDE4EE", "pass": "C9E7C2"}
VERDICT_FILLS = {"pass": "2E7D32", "warn": "E0A000", "fail": "C62828", "error": "C62828",
                 "incomplete": "757575"}


@dataclass(frozen=True)
class Style:
    """What a cell looks like; ``fill`` a key of FILLS / VERDICT_FILLS or a hex colour."""

    bold: bool = False
    size: float | None = None
    colour: str | None = None
    fill: str | None = None
    wrap: bool = False
    border: bool = False
    align: str | None = None       # left | center | right
    valign: str = "top"
    fmt: str | None = None
    # the hash, computed once: every cell looks its style up by it (Styles.sid)
    _hash: int = field(default=0, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_hash", hash((self.bold, self.size, self.colour, self.fill, self.wrap,
                                                self.border, self.align, self.valign, self.fmt)))

    def __hash__(self) -> int:
        return self._hash


PLAIN = Style()
BOLD = Style(bold=True)
TITLE = Style(bold=True, size=14)
CAPTION = Style(bold=True, size=12)
HEAD = Style(bold=True, fill="head", wrap=True, border=True)
LABEL = Style(bold=True, wrap=True)
CELL = Style(border=True)
WRAP = Style(wrap=True)
CELL_WRAP = Style(border=True, wrap=True)


def outcome_fill(outcome) -> str | None:
    o = str(outcome or "").lower()
    return o if o in ("fail", "error", "warn", "incomplete", "pending") else None


class Styles:
    """Prototype cells of one workbook, one per Style (their style arrays are copied)."""

    def __init__(self, wb) -> None:
        self.wb = wb
        self._protos: dict = {}
        self._sids: dict = {}

    def array(self, st: Style):
        proto = self._protos.get(st)
        if proto is None:
            from openpyxl.cell import WriteOnlyCell
            from openpyxl.styles import Alignment, Border, Font, PatternFill, Side

            ws = self.wb.worksheets[0] if self.wb.worksheets else None
            proto = WriteOnlyCell(ws)
            if st.bold or st.size or st.colour:
                proto.font = Font(name="Calibri", bold=st.bold, size=st.size or 11,
                                  color=st.colour)
            if st.fill:
                colour = (VERDICT_FILLS.get(st.fill[2:]) if st.fill.startswith("v-")
                          else FILLS.get(st.fill)) or st.fill
                proto.fill = PatternFill("solid", fgColor=colour)
            if st.wrap or st.align or st.valign:
                proto.alignment = Alignment(wrap_text=st.wrap, horizontal=st.align,
                                            vertical=st.valign)
            if st.border:
                thin = Side(style="thin", color="A0A0A0")
                proto.border = Border(left=thin, right=thin, top=thin, bottom=thin)
            if st.fmt:
                proto.number_format = st.fmt
            self._protos[st] = proto
        return proto._style

    def sid(self, st: Style) -> int:
        """The workbook's cell-style index of ``st`` (0: the default)."""
        got = self._sids.get(st)
        if got is None:
            if st == PLAIN:
                got = 0
            else:
                self.array(st)
                got = self._protos[st].style_id
            self._sids[st] = got
        return got


def lines_needed(text: str, width_units: float, size: float | None = None) -> int:
    """Printed lines of ``text`` wrapped in a cell ``width_units`` wide (an estimate that
    errs on the tall side, for merged cells, whose height Calc does not compute)."""
    per = max(1.0, width_units * CHARS_PER_UNIT * 11.0 / (size or 11.0) - 2)
    if size and size > 11:
        per *= 0.9  # headings are bold
    n = 0
    for part in str(text).split("\n"):
        # an unbroken token (a time stamp, a hash, JSON) breaks at odd places: fewer a line
        p = per if " " in part.strip() else per * 0.8
        n += max(1, math.ceil(len(part) / p))
    return n


@dataclass(frozen=True)
class Print:
    """The print set-up of one sheet."""

    orientation: str = "landscape"
    repeat_rows: tuple[int, int] | None = None   # header rows printed on every page


def page_setup(ws, pr: Print, header: dict) -> None:
    """A4, the orientation, narrow margins, fit to the width only, header rows repeated,
    and the header/footer of every page (``header``: see :func:`header_footer`)."""
    ws.page_setup.orientation = pr.orientation
    ws.page_setup.paperSize = 9  # A4
    ws.sheet_properties.pageSetUpPr.fitToPage = True
    ws.page_setup.fitToWidth = 1
    ws.page_setup.fitToHeight = 0
    m = ws.page_margins
    m.left = m.right = 0.5
    m.top = m.bottom = 0.75
    m.header = m.footer = 0.3
    if pr.repeat_rows:
        ws.print_title_rows = f"{pr.repeat_rows[0]}:{pr.repeat_rows[1]}"
    header_footer(ws, **header)


def _hf(text: str) -> str:
    return str(text).replace("&", "&&")


def header_footer(ws, report_id: str, campaign: str, signed: str) -> None:
    """Header: report id and campaign | sheet | page n of N. Footer: signed or unsigned."""
    hf = ws.HeaderFooter
    for part in (hf.oddHeader, hf.evenHeader, hf.firstHeader):
        part.left.text = _hf(f"Report {report_id} - campaign {campaign}")
        part.center.text = "&A"
        part.right.text = "Page &P of &N"
        for p in (part.left, part.center, part.right):
            p.size = 9
    for part in (hf.oddFooter, hf.evenFooter, hf.firstFooter):
        part.left.text = _hf(signed)
        part.right.text = _hf(f"fieldcal report {report_id}")
        for p in (part.left, part.right):
            p.size = 9
