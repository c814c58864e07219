"""Excel import: header detection under merged title rows, sheets as rounds or stations, safety."""

import io
import zipfile

import numpy as np
import openpyxl
import pytest

from fieldcal.errors import FieldcalError, FormatError, InputError
from fieldcal.io import ImportOptions, read_export
from fieldcal.io import xlsx as xlsx_mod


def workbook(path, sheets, title=True, units="mm"):
    wb = openpyxl.Workbook()
    wb.remove(wb.active)
    for name, rows in sheets.items():
        ws = wb.create_sheet(name)
        if title:
            ws["A1"] = f"Survey {name}"
            ws.merge_cells("A1:E2")
        start = 4 if title else 1
        for k, h in enumerate(["Point", f"X ({units})", f"Y ({units})", f"Z ({units})", "Comment"], 1):
            ws.cell(start, k, h)
        for r, (n, x, y, z) in enumerate(rows, start + 1):
            c = ws.cell(r, 1, n)
            c.data_type = "s"  # names are data, never formulas
            ws.cell(r, 2, x)
            ws.cell(r, 3, y)
            ws.cell(r, 4, z)
    wb.save(path)
    return str(path)


ROUND1 = [("=ERS1", 1.5, 2.5, 3.5), ("ERS2", -4.0, 5.25, "6.75")]
ROUND2 = [("=ERS1", 1.6, 2.6, 3.6), ("ERS2", -4.1, 5.35, 6.85)]


def test_sheets_as_rounds_with_merged_title(tmp_path):
    path = workbook(tmp_path / "w.xlsx", {"R1": ROUND1, "R2": ROUND2})
    res = read_export(path)
    assert res.format == "xlsx" and res.units == "mm"
    assert [o.round for o in res.observations] == [1, 1, 2, 2]
    assert res.names[0] == "=ERS1"
    assert res.xyz.tolist() == [[1.5, 2.5, 3.5], [-4.0, 5.25, 6.75], [1.6, 2.6, 3.6], [-4.1, 5.35, 6.85]]
    obs = res.observations[1]
    assert obs.source.sheet == "R1" and obs.source.line == 6
    assert obs.provenance("z").text == "6.75" and obs.provenance("z").column == 4


def test_sheets_as_stations_and_one_sheet(tmp_path):
    path = workbook(tmp_path / "w.xlsx", {"ST1": ROUND1, "ST2": ROUND2}, title=False, units="m")
    res = read_export(path, ImportOptions(sheets_as="station"))
    assert res.station_names() == ["ST1", "ST2"] and res.round_numbers() == [1]
    assert res.pointset(1, "ST2").get("ERS2").tolist() == [-4100.0, 5350.0, 6850.0]
    one = read_export(path, ImportOptions(sheet="ST2"))
    assert len(one) == 2
    with pytest.raises(InputError, match="no sheet 'nope'"):
        read_export(path, ImportOptions(sheet="nope"))


def test_bad_cell_names_the_sheet_cell(tmp_path):
    path = workbook(tmp_path / "w.xlsx", {"S": [("P1", 1, "12,3.4", 3)]}, title=False)
    with pytest.raises(FormatError) as info:
        read_export(path)
    assert info.value.one_line().endswith("w.xlsx[S]!C2: expected a number for 'y', found '12,3.4'")


def test_zip_bomb_and_member_limits(tmp_path, monkeypatch):
    bomb = io.BytesIO()
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("xl/workbook.xml", b"<" + b" " * 50_000_000 + b">")
    path = tmp_path / "bomb.xlsx"
    path.write_bytes(bomb.getvalue())
    with pytest.raises(FormatError, match="zip bomb"):
        read_export(str(path))
    monkeypatch.setattr(xlsx_mod, "MAX_MEMBERS", 3)
    good = workbook(tmp_path / "w.xlsx", {"S": ROUND1})
    with pytest.raises(FormatError, match="zip members"):
        read_export(good)
    monkeypatch.setattr(xlsx_mod, "MAX_MEMBERS", 2000)
    monkeypatch.setattr(xlsx_mod, "MAX_UNCOMPRESSED", 100)
    with pytest.raises(FormatError, match="unpacks to"):
        read_export(good)


def test_refuses_without_defusedxml(tmp_path, monkeypatch):
    import openpyxl.xml

    from fieldcal.io import xlsxsheet

    good = workbook(tmp_path / "w.xlsx", {"S": ROUND1})
    # a workbook the direct sheet reader does not take goes to openpyxl, which must use defusedxml
    monkeypatch.setattr(xlsxsheet, "open_book", lambda raw: (_ for _ in ()).throw(xlsxsheet.Unsupported("x")))
    monkeypatch.setattr(openpyxl.xml, "DEFUSEDXML", False)
    with pytest.raises(InputError, match="defusedxml"):
        read_export(good)
    # the direct reader parses the workbook's small XML parts with defusedxml only
    monkeypatch.undo()
    monkeypatch.setitem(__import__("sys").modules, "defusedxml", None)
    with pytest.raises(InputError, match="defusedxml"):
        read_export(good)


def test_not_a_workbook_and_no_header(tmp_path):
    path = tmp_path / "x.xlsx"
    path.write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(FieldcalError, match="not a valid .xlsx"):
        read_export(str(path))
    wb = openpyxl.Workbook()
    wb.active["A1"] = "nothing here"
    wb.save(tmp_path / "y.xlsx")
    with pytest.raises(FormatError, match="no sheet has a header row"):
        read_export(str(tmp_path / "y.xlsx"))
    np.testing.assert_equal(1, 1)
