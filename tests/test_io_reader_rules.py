"""One set of delimited-table rules for tracker exports and for distance/station tables:
quoted cells, the unit table, decimal commas and error positions (line, cell number)."""

from __future__ import annotations

import pytest

from fieldcal.errors import FormatError, InputError
from fieldcal.io import ImportOptions, read_export
from fieldcal.io.distances import read_distances, read_stations
from fieldcal.io.profiles import UNITS_MM, split_unit, unit_factor


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return str(p)


def test_quoted_cells_lose_their_quotes_in_both_readers(tmp_path):
    d = write(tmp_path, "d.csv", 'from,to,distance\n"M1","M2",5000.5\n"M 3","M1",4000\n')
    assert [(a, b, v) for a, b, v, _, _ in read_distances(d)] == [("M1", "M2", 5000.5), ("M 3", "M1", 4000.0)]
    e = write(tmp_path, "e.csv", 'name,x,y,z\n"P1",1,2,3\n"P,2",4,5,6\n')
    r = read_export(e, ImportOptions(units="mm"))
    assert r.names == ("P1", "P,2")
    s = write(tmp_path, "s.csv", '"M1",0,0,0\n"M2",1,0,0\n')
    assert read_stations(s).names == ("M1", "M2")


@pytest.mark.parametrize("unit", sorted(UNITS_MM))
def test_every_unit_of_the_table_is_read_by_both(tmp_path, unit):
    f = UNITS_MM[unit]
    e = write(tmp_path, "e.csv", f"name,x ({unit}),y ({unit}),z ({unit})\nP1,1,2,3\nP2,2,2,3\nP3,1,3,3\n")
    r = read_export(e)
    assert r.xyz[0].tolist() == pytest.approx([1 * f, 2 * f, 3 * f], rel=1e-15)
    d = write(tmp_path, "d.csv", f"from,to,distance [{unit}],sigma_{unit}\nM1,M2,2,0.5\n")
    (_, _, dist, sigma, _), = read_distances(d)
    assert dist == pytest.approx(2 * f, rel=1e-15) and sigma == pytest.approx(0.5 * f, rel=1e-15)


def test_um_and_ft_where_each_was_missing_before(tmp_path):
    # micrometres in an export header, feet in a distance table (each reader once lacked one)
    e = write(tmp_path, "e.csv", "name,x_um,y_um,z_um\nP1,1000,0,0\nP2,0,1000,0\nP3,0,0,1000\n")
    assert read_export(e).xyz[0].tolist() == [1.0, 0.0, 0.0]
    d = write(tmp_path, "d.csv", "from,to,distance_ft\nM1,M2,1\n")
    assert read_distances(d)[0][2] == pytest.approx(304.8)
    assert unit_factor("µm") == unit_factor("um") == 1e-3
    assert split_unit("Sigma X (µm)") == ("Sigma X", "µm") and split_unit("sigma_x") == ("sigma_x", None)


def test_unknown_unit_named_with_file_line_cell(tmp_path):
    d = write(tmp_path, "d.csv", "from,to,distance [furlong]\nM1,M2,1\n")
    with pytest.raises(InputError) as info:
        read_distances(d)
    assert info.value.one_line() == f"{d}:1:3: unknown length unit 'furlong'"
    e = write(tmp_path, "e.csv", "name,x [furlong],y [furlong],z [furlong]\nP1,1,2,3\n")
    with pytest.raises(InputError, match="unknown length unit 'furlong'"):
        read_export(e)


def test_decimal_comma_and_error_cells_follow_the_import_rules(tmp_path):
    d = write(tmp_path, "d.csv", "from;to;distance;sigma\nM1;M2;5000,25;0,01\nM2;M3;4000,5;0,01\n")
    assert [r[2] for r in read_distances(d)] == [5000.25, 4000.5]
    d = write(tmp_path, "d2.csv", "from,to,distance\nM1,M2,5000.25\nM2,M3,abc\n")
    with pytest.raises(FormatError) as info:
        read_distances(d)
    assert info.value.context == f"{d}:3:3" and "expected a number for 'distance', found 'abc'" in info.value.message
    e = write(tmp_path, "e.csv", "name,x,y,z\nP1,1,2,3\nP2,1,abc,3\n")
    with pytest.raises(FormatError) as info:
        read_export(e, ImportOptions(units="mm"))
    assert info.value.context == f"{e}:3:3" and "expected a number for 'y', found 'abc'" in info.value.message
