"""The byte-level paths of the importers and the --csv writer give exactly what the per-cell
rules give (fieldcal/io/bulk.py, fieldcal/io/csvout.py; docs/startup-and-import.md): the same
values bit for bit, the same refusals with the same file:line:col, and repr's text."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal.errors import FormatError
from fieldcal.io import ImportOptions, bulk, read_export
from fieldcal.io.csvout import _number_field, points_csv
from fieldcal.io.text import parse_column

CELL = st.one_of(
    st.text(alphabet="0123456789,.-+ \t", min_size=0, max_size=14),
    st.builds(lambda v, d: f"{v:.{d}f}", st.floats(-1e9, 1e9, allow_nan=False), st.integers(0, 8)),
    st.builds(lambda v, d, pad: " " * pad + f"{v:,.{d}f}" + " " * (3 - pad),
              st.floats(-1e9, 1e9, allow_nan=False), st.integers(0, 6), st.integers(0, 3)),
)

# columns as exports write them: one number of decimals throughout, thousands groups or not
SAME = st.tuples(st.integers(0, 7), st.sampled_from(["", ","]), st.integers(0, 2)).flatmap(
    lambda f: st.lists(st.floats(-1e10, 1e10, allow_nan=False).map(
        lambda v: " " * f[2] + format(v, f"{f[1]}.{f[0]}f")), min_size=1, max_size=8))


def cut(cells: list[str]):
    """The cells as bytes (one per line) and their bounds, as the importer hands them over."""
    text = "\n".join(cells) + "\n"
    buf = np.frombuffer(text.encode("ascii"), dtype=np.uint8)
    ends = np.flatnonzero(buf == 10)
    return buf, np.concatenate(([0], ends[:-1] + 1)), ends


@settings(max_examples=1500, deadline=None)
@given(cells=st.one_of(st.lists(CELL, min_size=1, max_size=8), SAME),
       decimal=st.sampled_from(["point", "comma", "thousands"]))
def test_a_column_the_bytes_accept_reads_as_the_cell_rules_read_it(cells, decimal):
    if decimal == "comma":
        cells = [c.replace(",", "").replace(".", ",") for c in cells]
    got = bulk.column(*cut(cells), decimal)
    try:
        want = parse_column(cells, "x", lambda i: f"f:{i + 1}", decimal=decimal)
    except FormatError:
        assert got is None  # never accepts what the rules refuse: they name the cell
        return
    if got is not None:
        assert got.tobytes() == want.tobytes()  # bit for bit, signed zeros too


def test_the_usual_columns_take_the_byte_path():
    for cells, decimal in ((["-1234.5678", "12.0000", "-0.0000", "+3.1000"], "point"),
                           (["  -2,698.6984", "12.5000 ", "1,000,000.0001"], "thousands"),
                           (["1234,567", "-0,500"], "comma"), (["12", "-7", "0"], "point")):
        got = bulk.column(*cut(cells), decimal)
        assert got is not None, cells
        assert got.tobytes() == parse_column(cells, "x", str, decimal=decimal).tobytes()


def test_text_column_gives_the_cells():
    cells = ["PT1", "", " a b ", "x"]
    buf, starts, ends = cut(cells)
    assert bulk.text_column(buf, starts, ends) == cells


@settings(max_examples=500, deadline=None)
@given(cells=st.lists(st.text(alphabet=" \t\x0b\x0c\x1c\x1f\ra'=", min_size=0, max_size=12), min_size=1,
                      max_size=8))
def test_stripped_cells_are_what_str_strip_gives(cells):
    buf, starts, ends = cut(cells)
    got = bulk.stripped(buf, starts, ends)
    if got is None:  # more than MAX_STRIP to cut at an end: the caller strips per cell
        assert any(len(c) - len(c.lstrip()) > bulk.MAX_STRIP or len(c) - len(c.rstrip()) > bulk.MAX_STRIP
                   for c in cells)
        return
    assert bulk.text_column(buf, *got) == [c.strip() for c in cells]


def test_sa_names_and_prefixed_names_read_alike_on_both_paths(tmp_path):
    head = "// AXES = CARTESIAN: X,  Y,  Z (mm)\n// Collection,  Group,  Point,  X,  Y,  Z\n"
    rows = [f"C,  G,  {'  ' * (i % 3)}{chr(39) + '=P' if i % 7 == 0 else 'P'}{i} \t,  {i}.25,  {-i}.5,  1.0\n"
            for i in range(30000)]
    fast = tmp_path / "fast.txt"
    fast.write_text(head + "".join(rows))
    slow = tmp_path / "slow.txt"  # a comment line in every chunk: the line path throughout
    slow.write_text(head + "".join(r if i % 5000 else "// note\n" + r for i, r in enumerate(rows)))
    a = read_export(str(fast), ImportOptions())
    b = read_export(str(slow), ImportOptions())
    assert a.names == b.names and a.xyz.tobytes() == b.xyz.tobytes()
    assert a.names[:3] == ("=P0", "P1", "P2") and a.names[7] == "=P7"


@settings(max_examples=300, deadline=None)
@given(values=st.lists(st.one_of(st.integers(-10**12, 10**12).map(lambda i: i / 10 ** 4),
                                 st.integers(-10**9, 10**9).map(lambda i: i / 10 ** 8),
                                 st.integers(-10**15, 10**15).map(float),
                                 st.sampled_from([0.0, -0.0, 1e-4, -1e-4, 0.1, 999999999999999.0])),
                       min_size=1, max_size=30))
def test_short_decimals_are_written_as_repr_writes_them(values):
    col = np.array(values)
    field = _number_field(col)
    if field is not None:
        width, fill = field
        chars, valid = np.zeros((width, len(col)), dtype=np.uint8), np.zeros((width, len(col)), dtype=bool)
        fill(chars, valid)
        got = [bytes(c[v]).decode() for c, v in zip(chars.T, valid.T)]
        assert got == [repr(v) for v in values]
    names = [f"P{i}" for i in range(len(values))]
    xyz = np.column_stack([col, col[::-1], -col])
    want = "name,x,y,z\n" + "".join(f"{n},{x!r},{y!r},{z!r}\n" for n, (x, y, z) in zip(names, xyz.tolist()))
    assert points_csv(names, xyz) == want


@pytest.mark.parametrize("bad, col, found", [("1.2.3", 2, "'1.2.3'"), ("", 3, "an empty cell"),
                                              ("1e", 4, "'1e'"), ("--1.0", 2, "'--1.0'")])
def test_a_bad_cell_in_a_big_file_is_named_as_before(tmp_path, bad, col, found):
    rows = [f"P{i},{i}.5000,{2 * i}.2500,{-3 * i}.1250" for i in range(1, 50001)]
    cells = rows[31234].split(",")
    cells[col - 1] = bad
    rows[31234] = ",".join(cells)
    path = tmp_path / "big.csv"
    path.write_text("name,x,y,z\n" + "\n".join(rows) + "\n")
    with pytest.raises(FormatError) as info:
        read_export(str(path), ImportOptions(units="mm"))
    assert info.value.context == f"{path}:31236:{col}"
    assert found in info.value.message


def test_byte_path_and_line_path_agree(tmp_path):
    rng = np.random.default_rng(3)
    xyz = rng.uniform(-5000, 5000, size=(30000, 3))
    rows = [f"P{i};{x:.3f};{y:.3f};{z:.3f};;;;".replace(".", ",") for i, (x, y, z) in enumerate(xyz)]
    fast = tmp_path / "fast.xyz"
    fast.write_text("\r\n".join(rows) + "\r\n")
    slow = tmp_path / "slow.xyz"  # a comment line in every chunk: the line path throughout
    slow.write_text("\r\n".join(r if i % 5000 else "// note\r\n" + r for i, r in enumerate(rows)) + "\r\n")
    a = read_export(str(fast), ImportOptions(units="mm"))
    b = read_export(str(slow), ImportOptions(units="mm"))
    assert a.names == b.names and a.xyz.tobytes() == b.xyz.tobytes()
    assert np.array_equal(a.xyz, np.round(xyz, 3))


def test_faro_stations_and_padding_read_alike_on_both_paths(tmp_path):
    head = ("Enabled\tFeature\tID\tx       \ty         \tz         \ti\tj\tk\tDev From Fit\t"
            "Device Position  \tProbe\tDevice Name\r\n")
    rng = np.random.default_rng(5)
    xyz = rng.uniform(-30000, 30000, size=(24000, 3))
    rows = [f"Checked\tF{i:06d}   \t1 \t{x:,.4f}\t{y:,.4f} \t {z:,.4f}\t \t \t \t11.1949     \t"
            f"Device Position {1 + (i // 9000)}\t38.1 \tV20003907682\r\n" for i, (x, y, z) in enumerate(xyz)]
    fast = tmp_path / "fast.txt"
    fast.write_text(head + "".join(rows))
    slow = tmp_path / "slow.txt"
    slow.write_text(head + "".join(r if i % 4000 else "// note\r\n" + r for i, r in enumerate(rows)))
    a = read_export(str(fast), ImportOptions())
    b = read_export(str(slow), ImportOptions())
    assert a.format == "faro" and a.station_names() == ["Device Position 1", "Device Position 2",
                                                         "Device Position 3"]
    assert a.names == b.names and a.stations == b.stations and a.xyz.tobytes() == b.xyz.tobytes()
    assert np.array_equal(a.xyz, np.round(xyz, 4))


def test_writer_blocks_mix_both_ways_and_keep_the_text(monkeypatch):
    from fieldcal.io import csvout

    monkeypatch.setattr(csvout, "BLOCK_ROWS", 7)
    rng = np.random.default_rng(2)
    xyz = np.round(rng.uniform(-100, 100, (50, 3)), 3)
    xyz[20:30] = rng.normal(size=(10, 3))  # long reprs: those blocks go through repr
    names = [f"=P{i}" if i % 5 == 0 else f"P,{i}" if i % 7 == 0 else f"P{i}" for i in range(50)]
    stations, rounds = [f"S{i % 3}" for i in range(50)], np.arange(50) % 4 + 1
    want = "name,x,y,z,station,round\n" + "".join(
        f"{csvout._text_column([n])[0]},{x!r},{y!r},{z!r},{s},{r}\n"
        for n, (x, y, z), s, r in zip(names, xyz.tolist(), stations, rounds.tolist()))
    assert points_csv(names, xyz, rounds, stations) == want


def test_the_written_file_is_the_text_block_by_block(tmp_path, monkeypatch):
    from fieldcal.io import csvout

    monkeypatch.setattr(csvout, "BLOCK_ROWS", 11)
    rng = np.random.default_rng(4)
    xyz = np.round(rng.uniform(-1000, 1000, (100, 3)), 4)
    xyz[40:45] = rng.normal(size=(5, 3))  # a block through repr
    names = [f"@P{i}" if i % 9 == 0 else f'P"{i}' if i % 13 == 0 else f"P{i}" for i in range(100)]
    rounds, stations = np.arange(100) % 2 + 1, ["S,1" if i % 3 else "S2" for i in range(100)]
    out = tmp_path / "out.csv"
    csvout.write_points_csv(str(out), names, xyz, rounds, stations)
    assert out.read_bytes() == csvout.points_csv(names, xyz, rounds, stations).encode("utf-8")
    monkeypatch.setattr(csvout, "BLOCK_ROWS", 1000)
    assert out.read_bytes() == csvout.points_csv(names, xyz, rounds, stations).encode("utf-8")


@settings(max_examples=300, deadline=None)
@given(cells=st.lists(st.sampled_from(["Device Position 1", "Device Position 2", "", "x" * 40, "x" * 41]),
                      min_size=1, max_size=6))
def test_same_text_tells_a_column_of_one_value(cells):
    buf, starts, ends = cut(cells)
    assert bulk.same_text(buf, starts, ends) == (len(set(cells)) == 1)
    buf2, starts2, ends2 = cut(cells + ["tail"])  # cells not at the end of the bytes too
    assert bulk.same_text(buf2, starts2[:-1], ends2[:-1]) == (len(set(cells)) == 1)


def test_rounds_are_written_as_they_are_never_prefixed():
    # the rounds column is integers (str of each): a negative one is not a formula to defuse
    # (a library caller's; an import's rounds are >= 1); the stations still are
    from fieldcal.io.csvout import points_csv_bytes

    got = points_csv_bytes(["a", "b"], [[1, 2, 3], [4, 5, 6]], rounds=[-1, 2], stations=["S", "=S"])
    assert got == b"name,x,y,z,station,round\na,1.0,2.0,3.0,S,-1\nb,4.0,5.0,6.0,'=S,2\n"
    slow = points_csv_bytes(["a", "b,c"], [[1, 2, 3], [4, 5, 6]], rounds=[-1, 2], stations=["S", "S"])
    assert slow.endswith(b"a,1.0,2.0,3.0,S,-1\n\"b,c\",4.0,5.0,6.0,S,2\n")
