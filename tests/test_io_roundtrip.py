"""Round trip (hypothesis): random point sets written in each layout read back exactly."""

import os
import tempfile

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal.io import ImportOptions, read_export
from fieldcal.io.spherical import from_xyz

FIRST = "ABCPQRxyz=+-@_"
REST = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdef0123456789_-.:=+@"


@st.composite
def points(draw, spaces=False, min_size=1, max_size=12):
    body = REST + (" " if spaces else "")
    name = st.builds(lambda a, b, star: (a + b).rstrip() + star, st.sampled_from(FIRST),
                     st.text(body, max_size=10), st.sampled_from(["", "*"]))
    names = draw(st.lists(name, min_size=min_size, max_size=max_size, unique=True))
    value = st.integers(-10**9, 10**9).map(lambda k: k / 10**4) | st.floats(-1e5, 1e5, allow_nan=False)
    xyz = [[draw(value) for _ in range(3)] for _ in names]
    return names, np.array(xyz, dtype=float).reshape(-1, 3)


def r(v) -> str:
    return repr(float(v))


def roundtrip(text: str, suffix: str, opts: ImportOptions, raw: bytes | None = None):
    fd, path = tempfile.mkstemp(suffix=suffix)
    with os.fdopen(fd, "wb") as fh:
        fh.write(raw if raw is not None else text.encode("utf-8"))
    try:
        return read_export(path, opts)
    finally:
        os.unlink(path)


def check(res, names, xyz):
    assert list(res.names) == names
    assert res.xyz.tolist() == xyz.tolist()


SETTINGS = settings(max_examples=40, deadline=None)


@SETTINGS
@given(points(spaces=True))
def test_sa_comma(pts):
    names, xyz = pts
    head = "// SpatialAnalyzer SA\n// AXES = CARTESIAN: X,  Y,  Z (mm)\n// Collection,  Group,  Point,  X,  Y,  Z\n\n"
    text = head + "".join(f"C 1,  G-1,  {n},  {r(x)},  {r(y)},  {r(z)}\n" for n, (x, y, z) in zip(names, xyz))
    check(roundtrip(text, ".txt", ImportOptions()), names, xyz)


@SETTINGS
@given(points())
def test_sa_space_point_only(pts):
    names, xyz = pts
    names = [n[:1] + " " + n[1:] if len(n) > 1 else n for n in names]  # single spaces survive
    head = "// AXES = CARTESIAN: X Y Z (mm)\n// Point X Y Z\n"
    text = head + "".join(f"{n} {x:.6e} {r(y)} {r(z)}\r\n" for n, (x, y, z) in zip(names, xyz))
    res = roundtrip(text, ".txt", ImportOptions())
    assert list(res.names) == names
    assert res.xyz[:, 0].tolist() == [float(f"{v:.6e}") for v in xyz[:, 0]]
    assert res.xyz[:, 1:].tolist() == xyz[:, 1:].tolist()


@SETTINGS
@given(points(spaces=True))
def test_faro(pts):
    names, xyz = pts
    text = "Enabled\tFeature\tID\tx   \ty   \tz   \ti\tj\tk\tDevice Position \tProbe\r\n" + "".join(
        f"Checked\t{n}   \t1 \t{x:,.4f}\t{y:,.4f} \t{z:,.4f}\t \t \t \tDevice Position 1\t38.1\r\n"
        for n, (x, y, z) in zip(names, xyz))
    res = roundtrip(text, ".txt", ImportOptions())
    assert res.format == "faro" and list(res.names) == names
    assert res.xyz.tolist() == [[float(f"{v:.4f}") for v in row] for row in xyz]


@SETTINGS
@given(points(), st.booleans())
def test_xyz_decimal_comma_or_point(pts, comma):
    names, xyz = pts
    fmt = (lambda v: r(v).replace(".", ",")) if comma else r
    text = "".join(f"{n};{fmt(x)};{fmt(y)};{fmt(z)};;;;\r\n" for n, (x, y, z) in zip(names, xyz))
    check(roundtrip(text, ".xyz", ImportOptions(format="xyz")), names, xyz)


@SETTINGS
@given(points(spaces=True), st.sampled_from([",", "\t", ";"]), st.booleans())
def test_csv_with_header_and_sigma(pts, sep, bom):
    names, xyz = pts
    sig = np.abs(xyz[:, ::-1]) / 1000
    rows = [sep.join(["Point", "X", "Y", "Z", "sx", "sy", "sz", "note"])]
    rows += [sep.join([n, *map(r, p), *map(r, s), ""]) for n, p, s in zip(names, xyz, sig)]
    raw = (b"\xef\xbb\xbf" if bom else b"") + "\n".join(rows).encode("utf-8")
    res = roundtrip("", ".csv", ImportOptions(units="mm"), raw)
    check(res, names, xyz)
    assert res.sigma.tolist() == sig.tolist()


@settings(max_examples=10, deadline=None)
@given(points(max_size=5))
def test_xlsx(pts):
    import openpyxl

    names, xyz = pts
    xyz = np.vectorize(lambda v: float(f"{v:.15g}"))(xyz)  # openpyxl writes 16 significant digits
    wb = openpyxl.Workbook()
    ws = wb.active
    ws.append(["Report"])
    ws.append(["name", "x", "y", "z"])
    for n, p in zip(names, xyz):
        ws.append([n, *map(float, p)])
        ws.cell(ws.max_row, 1).data_type = "s"
    fd, path = tempfile.mkstemp(suffix=".xlsx")
    os.close(fd)
    try:
        wb.save(path)
        check(read_export(path, ImportOptions(units="mm")), names, xyz)
    finally:
        os.unlink(path)


@SETTINGS
@given(points(), st.sampled_from(["deg", "gon", "rad"]), st.sampled_from(["ccw", "cw"]),
       st.sampled_from(["zenith", "elevation"]))
def test_spherical(pts, angles, hz, vertical):
    names, xyz = pts
    opts = ImportOptions(angles=angles, hz=hz, vertical=vertical, units="mm")
    read = from_xyz(xyz, opts)
    col = "V" if vertical == "zenith" else "El"
    text = f"name,Hz,{col},D\n" + "".join(f"{n},{r(h)},{r(v)},{r(d)}\n" for n, (h, v, d) in zip(names, read))
    res = roundtrip(text, ".csv", opts)
    assert list(res.names) == names
    np.testing.assert_allclose(res.xyz, xyz, rtol=0, atol=1e-9 * max(1.0, float(np.abs(xyz).max())))
