"""Library API: results, rounds, point sets, detection reasons, unit warnings, encodings."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fieldcal.errors import FormatError, InputError
from fieldcal.io import ImportOptions, read_alignment_matrix, read_export, read_exports
from fieldcal.io.pointtable import load_point_table

DATA = Path(__file__).parent / "data" / "io"


def test_result_rounds_pointsets_and_frozen_observations():
    res = read_export(str(DATA / "sa_cartesian.txt"))
    assert res.rounds_of() == [1, 2]
    r2 = res.pointset(2)
    assert r2.names == ("ERS1", "ERS 2 - upper") and r2.frame == "Frames::Station 1 (instrument)"
    assert [len(p) for p in res.pointsets()] == [3, 2]
    obs = res.observations[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        obs.x = 0.0  # type: ignore[misc]
    with pytest.raises(InputError, match="no observations for station"):
        res.pointset(3)
    assert res.raw == (DATA / "sa_cartesian.txt").read_bytes()


def test_files_are_rounds_in_order_per_station(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("station,name,x,y,z\nS,P1,1,2,3\nS,P1,1.5,2,3\n")
    b.write_text("station,name,x,y,z\nS,P1,2,2,3\n")
    res = read_exports([str(a), str(b)], ImportOptions(units="mm"))
    assert res.rounds.tolist() == [1, 2, 3]
    assert [f.path for f in res.files] == [str(a), str(b)]
    assert res.pointset(3).get("P1").tolist() == [2.0, 2.0, 3.0]


def test_unit_plausibility_warning(tmp_path):
    f = tmp_path / "hull.csv"
    f.write_text("name,x,y,z\nA,0,0,0\nB,5.0,0,0\nC,0,4.5,0.5\n")
    res = read_export(str(f), ImportOptions(units="mm"))
    assert res.warnings and "span only 5 mm" in res.warnings[0] and "metres" in res.warnings[0]
    assert not read_export(str(f), ImportOptions(units="m")).warnings


def test_units_conflict_and_decimal_comma_with_comma_separator(tmp_path):
    with pytest.raises(InputError, match="the file states m but mm was asked for"):
        read_export(str(DATA / "csv_header_m.csv"), ImportOptions(units="mm"))
    f = tmp_path / "c.csv"
    f.write_text("name,x,y,z\nA,1,2,3\n")
    with pytest.raises(InputError, match="decimal comma cannot be read from a comma-separated"):
        read_export(str(f), ImportOptions(units="mm", decimal="comma"))


def test_thousands_separators_only_for_faro(tmp_path):
    f = tmp_path / "t.txt"
    f.write_text("P1;1,234.5;2;3\n")
    with pytest.raises(FormatError, match="expected a number for 'x', found '1,234.5'"):
        read_export(str(f))


def test_latin1_names_and_cr_only_line_ends(tmp_path):
    f = tmp_path / "l.csv"
    f.write_bytes("name,x,y,z\rSt\xfctze,1,2,3\r".encode("latin-1"))
    res = read_export(str(f), ImportOptions(units="mm"))
    assert res.names == ("St\xfctze",) and res.lines.tolist() == [2]


def test_alignment_matrix_errors(tmp_path):
    f = tmp_path / "m.txt"
    f.write_text("1\t0\t0\t5\n0\t1\t0\t6\n0\t0\t1\t7\n0\t0\t0\t1\n")
    assert read_alignment_matrix(str(f))[:3, 3].tolist() == [5, 6, 7]
    f.write_text("1\t0\t0\t5\n0\t1\t0\t6\n0\t0\t1\t7\n0\t0\t1\t1\n")
    with pytest.raises(FormatError, match="0 0 0 1"):
        read_alignment_matrix(str(f))
    f.write_text("2\t0\t0\t5\n0\t1\t0\t6\n0\t0\t1\t7\n0\t0\t0\t1\n")
    with pytest.raises(FormatError, match="proper rotation"):
        read_alignment_matrix(str(f))


def test_point_table_delegates_plain_tables_are_mm(tmp_path):
    f = tmp_path / "plain.csv"
    f.write_text("A,1,2,3\nB,4,5,6\nC,7,8,9\n")
    ps = load_point_table(str(f))
    assert ps.names == ("A", "B", "C") and ps.xyz[2].tolist() == [7.0, 8.0, 9.0]
    sa = load_point_table(str(DATA / "sa_space_metres.txt"))
    assert sa.get("C").tolist() == [1000.0, 2000.0, 3000.0]
    faro = load_point_table(str(DATA / "faro_features.txt"), station="Device Position 2")
    assert faro.names == ("F1:1",)
    with pytest.raises(InputError, match="does not state its units"):
        load_point_table(str(f), default_units=None)
    np.testing.assert_array_equal(load_point_table(str(f), units="m").xyz[0], [1000.0, 2000.0, 3000.0])


def test_a_text_export_does_not_load_the_xlsx_reader():
    # docs/startup-and-import.md: fieldcal.io.xlsx (zipfile, the XML checks) loads with the
    # first workbook; a fresh interpreter shows what a text import loads
    import subprocess
    import sys

    code = ("import sys; from fieldcal.io import ImportOptions, read_export; "
            f"r = read_export({str(DATA / 'sa_cartesian.txt')!r}, ImportOptions()); "
            "print(len(r), sorted(m for m in ('fieldcal.io.xlsx', 'fieldcal.io.xlsxsheet', "
            "'fieldcal.io.xlsx_check', 'zipfile', 'xml.etree.ElementTree') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split(" ", 1)[1].strip() == "[]"
    assert int(out.split(" ", 1)[0]) > 0
