"""The direct sheet reader gives exactly openpyxl's read-only values, or hands the workbook
to openpyxl (Unsupported); it never misreads."""

from __future__ import annotations

import datetime
import io
import zipfile

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.io import ImportOptions, read_export, xlsxsheet

openpyxl = pytest.importorskip("openpyxl")


def openpyxl_rows(raw: bytes, sheet: str) -> list[list]:
    wb = openpyxl.load_workbook(io.BytesIO(raw), read_only=True, data_only=True)
    try:
        return [trim(list(r)) for r in wb[sheet].iter_rows(min_row=1, values_only=True)]
    finally:
        wb.close()


def trim(row: list) -> list:
    while row and row[-1] is None:
        row.pop()
    return row


def direct_rows(raw: bytes, sheet: str) -> list[list]:
    return [trim(list(r)) for r in xlsxsheet.open_book(raw).rows(sheet)]


def same(raw: bytes, sheet: str, may_step_aside: bool = False) -> None:
    try:
        a = direct_rows(raw, sheet)
    except xlsxsheet.Unsupported:
        assert may_step_aside
        return
    b = openpyxl_rows(raw, sheet)
    while a and not a[-1]:
        a.pop()
    while b and not b[-1]:
        b.pop()
    assert a == b


VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-10**15, 10**15),
    st.floats(allow_nan=False, allow_infinity=False, width=64),
    st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), max_size=8),
    st.sampled_from(["a&b", "<x>", "'q'", '"d"', " pad ", "=1+2", "ERS1", "é"]),
    st.datetimes(min_value=datetime.datetime(1901, 1, 1), max_value=datetime.datetime(2099, 1, 1)))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rows=st.lists(st.lists(VALUES, max_size=6), max_size=8))
def test_matches_openpyxl_on_openpyxl_workbooks(rows):
    wb = openpyxl.Workbook()
    ws = wb.active
    ws.title = "S & T"
    for r in rows:
        ws.append(r)
    buf = io.BytesIO()
    wb.save(buf)
    dated = any(isinstance(v, datetime.datetime) for r in rows for v in r)
    same(buf.getvalue(), "S & T", may_step_aside=dated)  # date cells: openpyxl makes dates


def handmade(sheet_xml: str, shared: str | None = None) -> bytes:
    """A workbook as Excel writes it: shared strings, styles on cells, rows with spans."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("[Content_Types].xml",
                   '<?xml version="1.0" encoding="UTF-8"?><Types xmlns="http://schemas.openxmlformats.org/'
                   'package/2006/content-types"><Default Extension="rels" ContentType="application/'
                   'vnd.openxmlformats-package.relationships+xml"/><Default Extension="xml" ContentType='
                   '"application/xml"/><Override PartName="/xl/workbook.xml" ContentType="application/'
                   'vnd.openxmlformats-officedocument.spreadsheetml.sheet.main+xml"/><Override PartName='
                   '"/xl/worksheets/sheet1.xml" ContentType="application/vnd.openxmlformats-'
                   'officedocument.spreadsheetml.worksheet+xml"/>'
                   + ('<Override PartName="/xl/sharedStrings.xml" ContentType="application/vnd.'
                      'openxmlformats-officedocument.spreadsheetml.sharedStrings+xml"/>' if shared else "")
                   + "</Types>")
        z.writestr("_rels/.rels",
                   '<?xml version="1.0" encoding="UTF-8"?><Relationships xmlns="http://schemas.openxmlformats.'
                   'org/package/2006/relationships"><Relationship Id="rId1" Type="http://schemas.'
                   'openxmlformats.org/officeDocument/2006/relationships/officeDocument" Target='
                   '"xl/workbook.xml"/></Relationships>')
        z.writestr("xl/workbook.xml",
                   '<?xml version="1.0" encoding="UTF-8" standalone="yes"?><workbook xmlns="http://schemas.'
                   'openxmlformats.org/spreadsheetml/2006/main" xmlns:r="http://schemas.openxmlformats.org/'
                   'officeDocument/2006/relationships"><sheets><sheet name="Points" sheetId="1" r:id="rId1"/>'
                   '</sheets></workbook>')
        z.writestr("xl/_rels/workbook.xml.rels",
                   '<?xml version="1.0" encoding="UTF-8"?><Relationships xmlns="http://schemas.openxmlformats.'
                   'org/package/2006/relationships"><Relationship Id="rId1" Type="http://schemas.'
                   'openxmlformats.org/officeDocument/2006/relationships/worksheet" Target="worksheets/'
                   'sheet1.xml"/><Relationship Id="rId2" Type="http://schemas.openxmlformats.org/'
                   'officeDocument/2006/relationships/sharedStrings" Target="sharedStrings.xml"/>'
                   '</Relationships>')
        z.writestr("xl/worksheets/sheet1.xml",
                   '<?xml version="1.0" encoding="UTF-8" standalone="yes"?><worksheet xmlns="http://schemas.'
                   'openxmlformats.org/spreadsheetml/2006/main" xmlns:x="http://schemas.openxmlformats.org/'
                   'spreadsheetml/2006/main" xmlns:x14ac="http://schemas.microsoft.com/office/'
                   'spreadsheetml/2009/9/ac"><sheetData>' + sheet_xml
                   + "</sheetData></worksheet>")
        if shared:
            z.writestr("xl/sharedStrings.xml",
                       '<?xml version="1.0" encoding="UTF-8"?><sst xmlns="http://schemas.openxmlformats.org/'
                       'spreadsheetml/2006/main">' + shared + "</sst>")
    return buf.getvalue()


SHARED = ('<si><t>Point</t></si><si><t>X (mm)</t></si><si><t>Y (mm)</t></si><si><t>Z (mm)</t></si>'
          '<si><r><t>ER</t></r><r><rPr><b/></rPr><t>S1</t></r></si>'
          '<si><t xml:space="preserve"> P&amp;2 </t><rPh sb="0" eb="1"><t>ignored</t></rPh></si>')


def test_excel_style_sheet_with_shared_strings_and_gaps(tmp_path):
    sheet = ('<row r="1" spans="1:4"><c r="A1" s="1" t="s"><v>0</v></c><c r="B1" s="1" t="s"><v>1</v></c>'
             '<c r="C1" t="s"><v>2</v></c><c r="D1" t="s"><v>3</v></c></row>'
             '<row r="3" spans="1:4" x14ac:dyDescent="0.25"><c r="A3" t="s"><v>4</v></c><c r="B3" s="2"><v>1.5'
             '</v></c><c r="C3"><f>B3*2</f><v>3</v></c><c r="D3" s="2"><v>-2.5E-3</v></c></row>'
             '<row r="4"><c r="A4" t="s"><v>5</v></c><c r="B4"><v>10</v></c><c r="D4"><v>7</v></c>'
             '<c r="C4" t="str"><v>oops</v></c></row>')
    raw = handmade(sheet, SHARED)
    with pytest.raises(xlsxsheet.Unsupported):  # C4 after D4: not the simple form, openpyxl reads it
        list(xlsxsheet.open_book(raw).rows("Points"))
    sheet = sheet.replace('<c r="D4"><v>7</v></c><c r="C4" t="str"><v>oops</v></c>',
                          '<c r="C4" t="str"><v>8</v></c><c r="D4"><v>7</v></c>')
    raw = handmade(sheet, SHARED)
    same(raw, "Points")
    assert direct_rows(raw, "Points")[2] == ["ERS1", 1.5, 3, -0.0025]
    path = tmp_path / "w.xlsx"
    path.write_bytes(raw)
    r = read_export(str(path), ImportOptions())
    assert r.names == ("ERS1", "P&2") and r.xyz.tolist() == [[1.5, 3.0, -0.0025], [10.0, 8.0, 7.0]]
    prov = r.observation(0).provenance("z")
    assert (prov.sheet, prov.line, prov.column, prov.text) == ("Points", 3, 4, "-0.0025")


@pytest.mark.parametrize("sheet", [
    '<x:row r="1"><x:c r="A1"><x:v>1</x:v></x:c></x:row>',          # a namespace prefix
    '<row r="1"><c r="A1" t="d"><v>2024-01-01T00:00:00</v></c></row>',  # ISO date cell
    '<row r="1"><c r="A1" t="inlineStr"><is><r><t>a</t></r></is></c></row>',  # rich inline text
    '<row r="1"><c t="s"><v>0</v></c></row>',                        # no cell reference
    '<row r="1"><c r="A1" t="s"><v>99</v></c></row>',                # bad shared string index
    '<row r="2"><c r="A2"><v>1</v></c></row><row r="1"><c r="A1"><v>1</v></c></row>',  # disorder
    '<row r="1"><c r="A1"><v>' + "9" * 5000 + '</v></c></row>',       # an int Python will not read
    '<row r="1"><c r="A1" t="inlineStr"><is><t>&nbsp;</t></is></c></row>',  # an undefined entity
])
def test_anything_else_goes_to_openpyxl(sheet):
    with pytest.raises(xlsxsheet.Unsupported):
        list(xlsxsheet.open_book(handmade(sheet, SHARED)).rows("Points"))


CELL_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                        st.floats(allow_nan=True, allow_infinity=True, width=64),
                        st.sampled_from(["", " ", "P1", "1.5", "1,5", "abc", "  7 "]))


NAMES = st.one_of(st.sampled_from(["A", "B", 7, 8.0, None, ""]), st.text(alphabet="ab1 ,.", max_size=3))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(rows=st.lists(st.tuples(NAMES,
                               CELL_VALUES, CELL_VALUES, CELL_VALUES, CELL_VALUES), min_size=1, max_size=5))
def test_bulk_columns_equal_the_row_by_row_reading(tmp_path, monkeypatch, rows):
    from fieldcal.errors import FieldcalError
    from fieldcal.io import xlsx

    wb = openpyxl.Workbook()
    ws = wb.active
    ws.append(["Point", "X (mm)", "Y (mm)", "Z (mm)", "sx (mm)"])
    for r in rows:
        ws.append(list(r))
    path = tmp_path / "b.xlsx"
    wb.save(path)

    def outcome():
        try:
            res = read_export(str(path), ImportOptions())
        except FieldcalError as exc:
            return ("error", exc.one_line())
        obs = [res.observation(i) for i in range(len(res))]
        return ("ok", res.names, res.xyz.tobytes(), None if res.sigma is None else res.sigma.tobytes(),
                [(o.provenance("x"), o.provenance("sx")) for o in obs])

    fast = outcome()
    monkeypatch.setattr(xlsx, "_fast_columns", lambda data, index: None)
    assert outcome() == fast


def test_date_formatted_cells_are_left_to_openpyxl(tmp_path):
    wb = openpyxl.Workbook()
    ws = wb.active
    ws.append(["Point", "X (mm)", "Y (mm)", "Z (mm)"])
    ws.append(["P1", 1.0, 2.0, datetime.datetime(2024, 5, 1)])
    buf = io.BytesIO()
    wb.save(buf)
    with pytest.raises(xlsxsheet.Unsupported, match="date"):
        list(xlsxsheet.open_book(buf.getvalue()).rows("Sheet"))
    assert xlsxsheet._is_date_format("yyyy-mm-dd") and xlsxsheet._is_date_format("[h]:mm")
    assert not xlsxsheet._is_date_format("0.000") and not xlsxsheet._is_date_format('0.0" mm"')


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(title=st.booleans(), blank_after_header=st.booleans(), skip=st.sets(st.integers(0, 6)),
       empty=st.booleans(), columns=st.booleans(), n=st.integers(1, 8))
def test_columns_handed_to_the_table_equal_the_row_lists(tmp_path, monkeypatch, title, blank_after_header,
                                                         skip, empty, columns, n):
    """Where the sheet is read column-wise the table builder takes the columns as they are;
    rows missing in the file, a title row, a blank row after the header, empty values and
    --columns give exactly what the same rows handed over as row lists give."""
    from fieldcal.errors import FieldcalError

    wb = openpyxl.Workbook()
    ws = wb.active
    r = 1
    if title:
        ws.cell(r, 1, "Survey"); r += 1  # noqa: E702
    if not columns:
        for j, h in enumerate(["Point", "X (mm)", "Y (mm)", "Z (mm)"], 1):
            ws.cell(r, j, h)
        r += 1
    r += blank_after_header
    for k in range(n):
        r += k in skip  # a row the file does not hold
        for j, v in enumerate([f"P{k}", k + 0.5, None if empty and k == n - 1 else 2 * k, 3], 1):
            ws.cell(r, j, v)
        r += 1
    path = tmp_path / "c.xlsx"
    wb.save(path)
    opts = ImportOptions(units="mm", columns=("name", "x", "y", "z") if columns else None)

    def outcome():
        try:
            res = read_export(str(path), opts)
        except FieldcalError as exc:
            return ("error", exc.one_line())
        return ("ok", res.names, res.xyz.tobytes(), [res.observation(i).provenance("y") for i in range(len(res))])

    handed = outcome()
    real = xlsxsheet._regular_rows
    monkeypatch.setattr(xlsxsheet, "_regular_rows",  # the same rows, as a list: read_sheet hands row lists
                        lambda body, strings: None if (got := real(body, strings)) is None else list(got))
    assert outcome() == handed
