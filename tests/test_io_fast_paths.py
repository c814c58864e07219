"""The importer's and the --csv writer's fast paths give exactly what the plain rules give:
thousands separators checked on a whole column, the chunked cell split, the column-wise CSV
writer (compared with the csv module row by row)."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal.errors import FormatError
from fieldcal.io import ImportOptions, read_export
from fieldcal.io.csvout import points_csv, safe_cell
from fieldcal.io.text import parse_column, parse_number

CELLS = st.lists(st.text(alphabet="0123456789,.-+eE \t", min_size=0, max_size=12), min_size=1, max_size=6)


def per_cell(cells, decimal):
    out = []
    for i, c in enumerate(cells):
        out.append(parse_number(c, "x", f"f:{i + 1}", decimal))
    return out


@settings(max_examples=400, deadline=None)
@given(cells=CELLS)
def test_thousands_column_matches_cell_by_cell(cells):
    try:
        want = per_cell(cells, "thousands")
    except FormatError as exc:
        with pytest.raises(FormatError) as info:
            parse_column(cells, "x", lambda i: f"f:{i + 1}", decimal="thousands")
        assert info.value.context == exc.context
        return
    got = parse_column(cells, "x", lambda i: f"f:{i + 1}", decimal="thousands")
    assert got.tolist() == want


def test_thousands_examples():
    good = ["-2,698.6984", "1,234,567", "12", "+1,000e3", " 2,000.5 "]
    assert parse_column(good, "x", str, decimal="thousands").tolist() == [-2698.6984, 1234567.0, 12.0, 1e6, 2000.5]
    for bad in ("1,2345", "1234,567", "1.234,567", "1e-3,000", ",123", "1,234,"):
        with pytest.raises(FormatError, match="expected a number"):
            parse_column(["1,000", bad], "x", lambda i: f"f:{i + 1}", decimal="thousands")


def reference_csv(names, xyz, rounds=None, stations=None) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name", "x", "y", "z"] + (["station", "round"] if rounds is not None else []))
    for i, name in enumerate(names):
        row = [safe_cell(name)] + [repr(float(v)) for v in xyz[i]]
        if rounds is not None:
            row += [safe_cell(stations[i]), int(rounds[i])]
        w.writerow(row)
    return buf.getvalue()


NAMES = st.lists(st.text(alphabet=st.sampled_from(list("ab1 ,\"'=+-@\t\r\néP")), min_size=1, max_size=6),
                 min_size=1, max_size=8)


@settings(max_examples=300, deadline=None)
@given(names=NAMES, seed=st.integers(0, 1000), with_rounds=st.booleans())
def test_points_csv_matches_the_csv_module(names, seed, with_rounds):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(len(names), 3)) * 10.0 ** rng.integers(-8, 8, size=(len(names), 3))
    if with_rounds:
        stations = [n[::-1] for n in names]
        rounds = rng.integers(1, 5, size=len(names))
        assert points_csv(names, xyz, rounds, stations) == reference_csv(names, xyz, rounds, stations)
    else:
        assert points_csv(names, xyz) == reference_csv(names, xyz)


def test_comment_and_blank_lines_anywhere_keep_line_numbers(tmp_path):
    rows = [f"P{i},{i}.5,{2 * i},{3 * i}" for i in range(1, 40001)]
    plain = tmp_path / "plain.csv"
    plain.write_text("name,x,y,z\n" + "\n".join(rows) + "\n")
    mixed = tmp_path / "mixed.csv"
    body = []
    for i, r in enumerate(rows):
        if i % 9973 == 5:
            body += ["# note", "", "  "]
        body.append(r)
    mixed.write_text("name,x,y,z\n" + "\n".join(body) + "\n\n")
    a = read_export(str(plain), ImportOptions(units="mm"))
    b = read_export(str(mixed), ImportOptions(units="mm"))
    assert a.names == b.names and np.array_equal(a.xyz, b.xyz)
    text = mixed.read_text().split("\n")
    for i in (0, 6, 20000, 39999):
        assert text[int(b.lines[i]) - 1].startswith(b.names[i] + ",")
        prov = b.observation(i).provenance("y")
        assert prov.line == b.lines[i] and prov.column == 3 and prov.text == text[prov.line - 1].split(",")[2]
