"""The byte-level paths for the usual sheet layout (fieldcal/io/xlsx_scan.py, the
column-wise reading in fieldcal/io/xlsxsheet.py) against the general ones, on random sheets
of that layout, also randomly corrupted: the same verdict, message and values, always."""

from __future__ import annotations

import io
import zipfile

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.errors import FormatError
from fieldcal.io import xlsx_check, xlsx_scan, xlsxsheet
from tests.test_io_xlsxsheet import SHARED, handmade

N_SHARED = SHARED.count("<si>")
HEAD = ('<?xml version="1.0" encoding="UTF-8" standalone="yes"?>\n<worksheet xmlns="http://schemas.'
        'openxmlformats.org/spreadsheetml/2006/main"><dimension ref="A1:D9"/><sheetData>')
TAIL = '</sheetData><pageMargins left="0.7" right="0.7" top="0.75" bottom="0.75"/></worksheet>'
NUMBERS = st.sampled_from(["1.5", "-2.5E-3", "10", " 3 ", "7.", ".25", "1e400", "0", "12345.6789",
                           "9" * 70, "1.2.3", "", "x", "+4"])
CELLS = st.one_of(
    st.tuples(st.just(""), NUMBERS), st.tuples(st.just("n"), NUMBERS),
    st.tuples(st.just("s"), st.sampled_from(["0", "3", str(N_SHARED), "99", " 1", ""])),
    st.tuples(st.just("b"), st.sampled_from(["0", "1", "2"])),
    st.tuples(st.just("str"), st.sampled_from(["oops", "a&amp;b", "", "q>r"])),
    st.tuples(st.just("inlineStr"), st.sampled_from(["PT1", " pad ", "P&amp;2", ""])),
    st.tuples(st.just("d"), st.sampled_from(["2024-01-01", "soon"])),
    st.tuples(st.just("none"), st.just("")))
TOKENS = [b'<c r="A0">', b'<c r="XFE1"', b'<c r="A1048577"', b"<v>x</v>", b"<v/>", b' t="q"', b' s="2"',
          b"</row>", b"<row>", b"<c>", b"</c>", b"<v>", b"</v>", b"&amp;", b"&bad;", b"<x/>", b"<!--",
          b"\x00", b"\xff", b" r=\"B2\"", b"<c r=\"A1\"/>"]


def cell(ref: str, kind: str, value: str, style: str) -> str:
    if kind == "none":
        return f'<c r="{ref}"{style}/>'
    t = f' t="{kind}"' if kind else ""
    attrs = t + style if style.startswith(" s=\"9") else style + t
    if kind == "inlineStr":
        return f'<c r="{ref}"{attrs}><is><t>{value}</t></is></c>'
    return f'<c r="{ref}"{attrs}><v>{value}</v></c>'


@st.composite
def sheets(draw) -> bytes:
    layout = draw(st.lists(CELLS, min_size=1, max_size=4))
    rows, number = [], 0
    for _ in range(draw(st.integers(1, 6))):
        number += draw(st.sampled_from([1, 1, 1, 2]))
        kinds = layout if draw(st.booleans()) or not rows else draw(st.lists(CELLS, min_size=1, max_size=4))
        styles = draw(st.lists(st.sampled_from(["", ' s="1"', ' s="9"']), min_size=len(kinds),
                               max_size=len(kinds)))
        cells = "".join(cell(f"{chr(65 + j)}{number}", k, v if draw(st.booleans()) else layout[0][1], s)
                        for j, ((k, v), s) in enumerate(zip(kinds, styles)))
        spans = draw(st.sampled_from(["", ' spans="1:4"']))
        rows.append(f'<row r="{number}"{spans}>{cells}</row>')
    xml = bytearray((HEAD + "".join(rows) + TAIL).encode())
    for _ in range(draw(st.integers(0, 3))):
        i = draw(st.integers(0, len(xml) - 1))
        op = draw(st.sampled_from(["set", "cut", "dup", "token"]))
        if op == "set":
            xml[i] = draw(st.integers(0, 255))
        elif op == "cut":
            del xml[i:i + draw(st.integers(1, 30))]
        elif op == "dup":
            xml[i:i] = xml[i:i + draw(st.integers(1, 30))]
        else:
            xml[i:i] = draw(st.sampled_from(TOKENS))
    return bytes(xml)


def check_outcome(raw: bytes, monkeypatch, proof: bool) -> str:
    with monkeypatch.context() as m:
        if not proof:
            m.setattr(xlsx_check, "proven_clean", lambda *a: False)
        try:
            xlsx_check.check_workbook(raw, "f.xlsx")
        except FormatError as exc:
            return f"{exc.context}: {exc.message}"
    return "ok"


def read_outcome(raw: bytes, monkeypatch, columnwise: bool, proven: dict | None = None):
    with monkeypatch.context() as m:
        if not columnwise:
            m.setattr(xlsxsheet, "_regular_rows", lambda *a: None)
        try:
            book = xlsxsheet.open_book(raw)
            book.proven = proven
            return [list(r) for r in book.rows("Points")]
        except xlsxsheet.Unsupported:
            return "unsupported"


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(xml=sheets(), with_strings=st.booleans())
def test_fast_paths_agree_with_the_general_ones(monkeypatch, xml, with_strings):
    raw = _workbook(xml, with_strings)
    assert check_outcome(raw, monkeypatch, True) == check_outcome(raw, monkeypatch, False)
    if xlsx_scan.proven_clean(xml, N_SHARED if with_strings else 0):
        assert check_outcome(raw, monkeypatch, False) == "ok"
    if check_outcome(raw, monkeypatch, False) == "ok":
        proven = xlsx_check.check_workbook(raw, "f.xlsx")  # sheets the direct reader need not re-check
        assert read_outcome(raw, monkeypatch, True, proven) == read_outcome(raw, monkeypatch, False)


def _workbook(sheet_part: bytes, with_strings: bool = True) -> bytes:
    """handmade()'s workbook (with or without its string table) with this exact sheet part."""
    src = zipfile.ZipFile(io.BytesIO(handmade('<row r="1"><c r="A1"><v>1</v></c></row>',
                                              SHARED if with_strings else None)))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = sheet_part if info.filename == "xl/worksheets/sheet1.xml" else src.read(info.filename)
            dst.writestr(info.filename, data)
    return out.getvalue()


@pytest.mark.parametrize("kinds", [("inlineStr", "n", "n", "n"), ("s", "", "", "")])
def test_the_usual_layout_takes_the_fast_paths(kinds):
    """An export as trackers and openpyxl write it is proven clean and read column-wise (so
    the agreement above covers the paths the bench measures)."""
    rows = "".join(f'<row r="{r}">' + "".join(cell(f"{chr(65 + j)}{r}", k, "1" if k == "s" else
                                                   ("PT1" if k == "inlineStr" else f"{r}.5"), "")
                                              for j, k in enumerate(kinds)) + "</row>"
                   for r in range(1, 50))
    xml = (HEAD + rows + TAIL).encode()
    assert xlsx_scan.proven_clean(xml, N_SHARED)
    assert xlsx_scan.proven_clean(xml, 0) == ("s" not in kinds)  # no string table: index 1 is outside
    assert xlsxsheet._BODY_RE.fullmatch(rows)  # the proven form is inside the reader's simple form
    body = rows
    values = xlsxsheet._regular_rows(body, ["a", "b"])
    assert values is not None and list(values) == [list(r) for r in xlsxsheet._row_values(body, ["a", "b"])]


def test_unknown_encoding_is_bad_input_naming_the_sheet(monkeypatch):
    """Found by the agreement test: expat and the element tree raised LookupError (exit 3)."""
    raw = _workbook((HEAD.replace("UTF-8", "TF-8") + '<row r="1"><c r="A1"><v>1</v></c></row>' + TAIL).encode())
    for proof in (True, False):
        assert check_outcome(raw, monkeypatch, proof) == \
            "f.xlsx[Points]: the sheet's XML declares an unknown encoding (unknown encoding: TF-8)"
    with monkeypatch.context() as m:
        m.setattr(xlsx_check, "_check_sheet_fast", lambda *a: False)
        with pytest.raises(FormatError, match="unknown encoding"):
            xlsx_check.check_workbook(raw, "f.xlsx")
