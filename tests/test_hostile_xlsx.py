"""Malformed workbook contents through the public import function: exit 2 (an InputError)
naming ``file[sheet]!cell``, never a traceback (docs/records.md). The checks sit before
any reader parses the cells, so these tests hold whichever xlsx reader is in use."""

from __future__ import annotations

import io
import re
import zipfile

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.errors import FieldcalError, InputError
from fieldcal.io import ImportOptions, read_export

SHEET = "xl/worksheets/sheet1.xml"


def _workbook() -> bytes:
    import openpyxl

    wb = openpyxl.Workbook()
    ws = wb.active
    ws.title = "Round 1"
    ws.append(["Name", "X [mm]", "Y [mm]", "Z [mm]"])
    for i in range(5):
        ws.append([f"P{i}", 1000.0 + i, 2000.5 - i, 30.25 * i])
    buf = io.BytesIO()
    wb.save(buf)
    return buf.getvalue()


GOOD = _workbook()


def rezip(raw: bytes, member: str, change, compress_type=zipfile.ZIP_DEFLATED) -> bytes:
    src = zipfile.ZipFile(io.BytesIO(raw))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename == member:
                data = change(data)
                dst.writestr(info.filename, data, compress_type=compress_type)
            else:
                dst.writestr(info, data)
    return out.getvalue()


def sheet_xml() -> str:
    return zipfile.ZipFile(io.BytesIO(GOOD)).read(SHEET).decode()


def write(tmp_path, raw: bytes):
    p = tmp_path / "exp.xlsx"
    p.write_bytes(raw)
    return p


def import_err(path) -> InputError:
    with pytest.raises(InputError) as err:
        read_export(str(path), ImportOptions(format="xlsx"))
    return err.value


def test_good_workbook_imports(tmp_path):
    res = read_export(str(write(tmp_path, GOOD)), ImportOptions(format="xlsx"))
    assert len(res.observations) == 5


def test_truncated_sheet_xml(tmp_path):
    p = write(tmp_path, rezip(GOOD, SHEET, lambda d: d[: len(d) // 2]))
    e = import_err(p)
    assert e.context == f"{p}[Round 1]" and "truncated" in e.message


@pytest.mark.parametrize("bad", ["B0", "ZZZZ3", "A99999999", "3A", "B-2", "XFE1"])
def test_bad_cell_reference(tmp_path, bad):
    xml = sheet_xml()
    first = re.search(r'<c r="B2"', xml)
    assert first
    p = write(tmp_path, rezip(GOOD, SHEET, lambda d: d.decode().replace(
        '<c r="B2"', f'<c r="{bad}"', 1).encode()))
    e = import_err(p)
    assert e.context == f"{p}[Round 1]!{bad}" and "bad cell reference" in e.message


def _set_value(d: bytes, cell: str, new: str, t: str | None = None) -> bytes:
    xml = d.decode()
    m = re.search(rf'<c r="{cell}"([^>]*)><v>[^<]*</v></c>', xml)
    assert m, cell
    attrs = re.sub(r'\s*t="[^"]*"', "", m.group(1)) + (f' t="{t}"' if t else "")
    return (xml[:m.start()] + f'<c r="{cell}"{attrs}><v>{new}</v></c>' + xml[m.end():]).encode()


@pytest.mark.parametrize("value, t", [("twelve", None), ("1" * 5000, None), ("1.5.6", "n"),
                                      ("2", "b"), ("99999", "s"), ("noon", "d")])
def test_bad_cell_values(tmp_path, value, t):
    p = write(tmp_path, rezip(GOOD, SHEET, lambda d: _set_value(d, "C3", value, t)))
    e = import_err(p)
    assert e.context == f"{p}[Round 1]!C3", e


@pytest.mark.parametrize("cell, value", [("B3", "1e400"), ("D4", "-1e999")])
def test_an_infinite_coordinate_is_refused_with_its_cell(tmp_path, cell, value):
    """As a delimited export does: 'expected a finite number', never an imported null."""
    p = write(tmp_path, rezip(GOOD, SHEET, lambda d: _set_value(d, cell, value, "n")))
    e = import_err(p)
    assert e.context == f"{p}[Round 1]!{cell}" and "expected a finite number" in e.message, e


def test_unknown_cell_type(tmp_path):
    p = write(tmp_path, rezip(GOOD, SHEET, lambda d: d.decode().replace(
        '<c r="B3" t="n"', '<c r="B3" t="zz"', 1).encode()))
    assert import_err(p).context == f"{p}[Round 1]!B3"


def test_unsupported_zip_compression(tmp_path):
    p = write(tmp_path, rezip(GOOD, SHEET, lambda d: d, compress_type=zipfile.ZIP_BZIP2))
    e = import_err(p)
    assert e.context == str(p) and "compression method 12" in e.message


def test_unsupported_zip_version_field(tmp_path):
    raw = bytearray(GOOD)
    # compression method 99 (AES) in every local and central header
    for sig, off in ((b"PK\x03\x04", 8), (b"PK\x01\x02", 10)):
        for m in re.finditer(re.escape(sig), bytes(raw)):
            raw[m.start() + off:m.start() + off + 2] = (99).to_bytes(2, "little")
    e = import_err(write(tmp_path, bytes(raw)))
    assert "compression method 99" in e.message or "not a valid" in e.message


def test_zip_version_too_new_is_bad_input(tmp_path):
    raw = bytearray(GOOD)
    m = re.search(re.escape(b"PK\x01\x02"), bytes(raw))  # "version needed to extract": 12.7
    raw[m.start() + 6:m.start() + 8] = (127).to_bytes(2, "little")
    e = import_err(write(tmp_path, bytes(raw)))
    assert e.context == str(tmp_path / "exp.xlsx") and "not a valid .xlsx workbook (zip file version 12.7)" in e.message


def test_zip_bomb(tmp_path):
    p = write(tmp_path, rezip(GOOD, SHEET, lambda d: d + b" " * 50_000_000))
    e = import_err(p)
    assert "zip bomb" in e.message and e.context == str(p)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_mutated_sheets_never_crash(tmp_path, data):
    """Random byte edits of the sheet XML: a clean result or an InputError, nothing else."""
    xml = bytearray(zipfile.ZipFile(io.BytesIO(GOOD)).read(SHEET))
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(0, len(xml) - 1))
        op = data.draw(st.sampled_from(["set", "cut", "dup"]))
        if op == "set":
            xml[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del xml[i:i + data.draw(st.integers(1, 50))]
        else:
            xml[i:i] = xml[i:i + data.draw(st.integers(1, 50))]
    p = write(tmp_path, rezip(GOOD, SHEET, lambda d: bytes(xml)))
    try:
        read_export(str(p), ImportOptions(format="xlsx"))
    except FieldcalError as exc:
        assert exc.exit_code == 2 and str(p) in str(exc), exc


def _check_outcome(raw: bytes, fast: bool, monkeypatch) -> str:
    from fieldcal.errors import FormatError
    from fieldcal.io import xlsx_check

    with monkeypatch.context() as m:
        if not fast:
            m.setattr(xlsx_check, "_check_sheet_fast", lambda *a: False)
        try:
            xlsx_check.check_workbook(raw, "f.xlsx")
        except FormatError as exc:
            return f"{exc.context}: {exc.message}"
    return "ok"


TOKENS = [b'<c r="A0">', b'<c r="XFE1"', b"<v>x</v>", b"<v/>", b' t="q"', b' t="b"', b' t="s"', b"<v>9</v>",
          b"</row>", b"<row>", b"<c>", b"</c>", b"<v>", b"</v>", b"&amp;", b"&bad;", b"<x/>", b" r=\"B2\""]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_fast_sheet_check_agrees_with_the_element_tree_check(monkeypatch, data):
    """The expat-callback check (fieldcal/io/xlsx_check.py) refuses exactly what the element
    tree check refuses, with the same message, on randomly edited sheets."""
    xml = bytearray(zipfile.ZipFile(io.BytesIO(GOOD)).read(SHEET))
    for _ in range(data.draw(st.integers(1, 5))):
        i = data.draw(st.integers(0, len(xml) - 1))
        op = data.draw(st.sampled_from(["set", "cut", "dup", "token"]))
        if op == "set":
            xml[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del xml[i:i + data.draw(st.integers(1, 50))]
        elif op == "dup":
            xml[i:i] = xml[i:i + data.draw(st.integers(1, 50))]
        else:
            xml[i:i] = data.draw(st.sampled_from(TOKENS))
    raw = rezip(GOOD, SHEET, lambda d: bytes(xml))
    assert _check_outcome(raw, True, monkeypatch) == _check_outcome(raw, False, monkeypatch)
