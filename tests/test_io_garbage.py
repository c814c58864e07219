"""Garbage (hypothesis): random mutations of valid files never raise anything but FieldcalError."""

import io
import json
import os
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.errors import FieldcalError
from fieldcal.io import ImportOptions, read_export

DATA = Path(__file__).parent / "data" / "io"
VALID = ["sa_cartesian.txt", "sa_space_metres.txt", "sa_spherical.txt", "faro_features.txt", "xyz_comma.xyz",
         "csv_header_m.csv", "tsv_sigma.tsv", "vstars_bundle.csv", "spherical_deg_zenith.csv"]
SEEDS = {name: (DATA / name).read_bytes() for name in VALID}
OPTIONS = {name: json.loads((DATA / (name.rsplit(".", 1)[0] + ".expected.json")).read_text())["options"]
           for name in VALID}
NASTY = [b"\x00", b"\xff", b",", b";", b"\t", b" ", b"\r", b"\n", b"1,5", b"nan", b"inf", b"1e999", b"-", b"=",
         b"//", b"#", b'"', b"\xef\xbb\xbf", b"1_0", b"\xd9\xa1", b"PK\x03\x04"]

mutation = st.tuples(st.sampled_from(["insert", "delete", "replace", "dupline", "truncate"]),
                     st.floats(0, 1), st.sampled_from(NASTY) | st.binary(min_size=1, max_size=4))


def mutate(data: bytes, ops) -> bytes:
    for op, where, chunk in ops:
        pos = int(where * len(data))
        if op == "insert":
            data = data[:pos] + chunk + data[pos:]
        elif op == "delete":
            data = data[:pos] + data[pos + len(chunk):]
        elif op == "replace":
            data = data[:pos] + chunk + data[pos + len(chunk):]
        elif op == "dupline":
            lines = data.split(b"\n")
            k = int(where * (len(lines) - 1)) if lines else 0
            data = b"\n".join(lines[:k + 1] + lines[k:])
        else:
            data = data[:pos]
    return data


def attempt(data: bytes, suffix: str, options: dict) -> None:
    fd, path = tempfile.mkstemp(suffix=suffix)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    try:
        for opts in (ImportOptions(**options), ImportOptions(units="mm")):
            try:
                res = read_export(path, opts)
            except FieldcalError:
                continue
            for obs in res.iter_observations():  # building observations must not crash either
                assert obs.point
    finally:
        os.unlink(path)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(VALID), st.lists(mutation, min_size=1, max_size=4))
def test_mutated_text_exports(name, ops):
    attempt(mutate(SEEDS[name], ops), Path(name).suffix, OPTIONS[name])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(mutation, min_size=1, max_size=3))
def test_mutated_workbook(ops):
    import openpyxl

    wb = openpyxl.Workbook()
    ws = wb.active
    ws.append(["name", "x (mm)", "y (mm)", "z (mm)"])
    ws.append(["P1", 1.0, 2.0, 3.0])
    buf = io.BytesIO()
    wb.save(buf)
    attempt(mutate(buf.getvalue(), ops), ".xlsx", {})


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes(data):
    attempt(data, ".txt", {})
