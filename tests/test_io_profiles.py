"""Import profiles: presets, YAML profiles with line-numbered errors, the shipped template."""

from pathlib import Path

import pytest

from fieldcal.errors import InputError
from fieldcal.io import PRESETS, ImportOptions, load_profile, parse_columns, read_export

ROOT = Path(__file__).resolve().parent.parent


def test_presets_state_what_formats_imply():
    assert set(PRESETS) >= {"sa", "faro", "metrolog", "csv", "xlsx", "spherical"}
    assert PRESETS["faro"].units == "mm" and PRESETS["metrolog"].units == "mm"
    assert PRESETS["csv"].units is None  # generic CSV must state its units
    assert load_profile("faro") is PRESETS["faro"]


def test_template_loads_and_reads_its_layout(tmp_path):
    opts = load_profile(str(ROOT / "templates" / "import-profile.yaml"))
    assert opts.format == "csv" and opts.separator == "semicolon" and opts.decimal == "comma"
    assert opts.columns[:4] == ("name", "x", "y", "z")
    f = tmp_path / "site.txt"
    f.write_text("P1;1,5;2,5;3,5;0,01;0,02;0,03;x;left door\n", encoding="utf-8")
    res = read_export(str(f), opts)
    assert res.xyz.tolist() == [[1.5, 2.5, 3.5]] and res.sigma.tolist() == [[0.01, 0.02, 0.03]]
    assert res.observations[0].comment == "left door"


def test_profile_errors_name_file_and_line(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text("format: csv\nunits: mm\ncolour: red\n")
    with pytest.raises(InputError) as info:
        load_profile(str(bad))
    assert info.value.one_line() == f"{bad}:3: unknown key 'colour' in the import profile"
    bad.write_text("format: csv\nhz: left\n")
    with pytest.raises(InputError, match="hz must be one of ccw, cw"):
        load_profile(str(bad))
    bad.write_text("format: [csv\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_profile(str(bad))
    bad.write_text("- a\n- b\n")
    with pytest.raises(InputError, match="mapping"):
        load_profile(str(bad))


def test_flags_override_profile_and_columns_checked():
    opts = PRESETS["spherical"].merged(angles="gon", hz=None)
    assert opts.angles == "gon" and opts.hz is None and opts.format == "spherical"
    assert parse_columns("name,x,-,y,z") == ("name", "x", "skip", "y", "z")
    with pytest.raises(InputError, match="unknown column 'w'"):
        parse_columns("name,x,y,w")
    with pytest.raises(InputError, match="no 'name'"):
        parse_columns("x,y,z")
    with pytest.raises(InputError, match="unknown length unit"):
        read_export("whatever.csv", ImportOptions(units="furlong"))
