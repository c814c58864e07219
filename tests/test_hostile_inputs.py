"""Hostile export lists and recipes: exit 2 naming campaign.yaml and its line, never a hang
or a crash, nothing imported (docs/records.md)."""

from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path

import pytest
import yaml
from campaign_helpers import make_campaign, seed_site
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.errors import FieldcalError, InputError


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    return make_campaign(tmp_path_factory.mktemp("hostile"), seed_site())


@pytest.fixture
def camp(template, tmp_path):
    folder = tmp_path / "camp"
    shutil.copytree(template, folder)
    return folder


def set_first_export(folder: Path, value: str, **top) -> None:
    p = folder / "campaign.yaml"
    doc = yaml.safe_load(p.read_text())
    st0 = next(iter(doc["procedures"][0]["stations"].values()))
    st0["exports"][0] = value
    doc.update(top)
    p.write_text(yaml.safe_dump(doc, sort_keys=False))


def run_err(folder) -> InputError:
    from fieldcal.app.campaigns import run
    from fieldcal.store import Store

    with pytest.raises(InputError) as err:
        run(folder)
    with Store.open(folder / "fieldcal.db", readonly=True) as st:
        assert st.imports(include_superseded=True) == []  # nothing imported
    return err.value


def test_fifo_is_refused_without_hanging(camp):
    fifo = camp / "exports" / "pipe.txt"
    os.mkfifo(fifo)
    set_first_export(camp, "exports/pipe.txt")
    done = threading.Event()
    result = {}

    def go():
        try:
            result["err"] = run_err(camp)
        finally:
            done.set()

    t = threading.Thread(target=go, daemon=True)
    t.start()
    if not done.wait(timeout=300):  # a hang: unblock it so the suite can go on, then fail
        with open(fifo, "wb"):
            pass
        pytest.fail("run hung on a FIFO")
    e = result["err"]
    assert "a FIFO" in e.message and e.context.startswith(str(camp / "campaign.yaml") + ":")


@pytest.mark.parametrize("value, expect", [
    ("exports", "is a directory"),
    ("exports/a\x00b.txt", "NUL byte"),
    ("exports/" + "n" * 300 + ".txt", "File name too long"),
    ("/dev/zero", "outside the campaign folder"),
    ("../elsewhere.txt", "outside the campaign folder"),
])
def test_bad_export_entries(camp, value, expect):
    (camp.parent / "elsewhere.txt").write_text("A 1 2 3\n")
    set_first_export(camp, value)
    e = run_err(camp)
    assert expect in e.message and e.context.startswith(str(camp / "campaign.yaml") + ":"), e


def test_device_refused_even_when_outside_is_allowed(camp):
    set_first_export(camp, "/dev/zero", allow_outside=True)
    e = run_err(camp)
    assert "a character device" in e.message and "/dev/zero" in e.message


def test_symlink_leaving_the_folder_is_refused(camp, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("A 1 2 3\n")
    (camp / "exports" / "link.txt").symlink_to(secret)
    set_first_export(camp, "exports/link.txt")
    assert "outside the campaign folder" in run_err(camp).message


def test_outside_export_allowed_by_the_manifest(camp, tmp_path):
    from fieldcal.app.campaigns import run

    p = camp / "campaign.yaml"
    doc = yaml.safe_load(p.read_text())
    st0 = next(iter(doc["procedures"][0]["stations"].values()))
    outside = tmp_path / "outside.txt"
    shutil.copyfile(camp / st0["exports"][0], outside)
    st0["exports"][0] = str(outside)
    doc["allow_outside"] = True
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    rep = run(camp)
    assert rep.outcome in ("pass", "warn")


def test_size_is_checked_before_reading(tmp_path):
    from fieldcal.fileio import read_input

    big = tmp_path / "big.txt"
    with open(big, "wb") as fh:
        fh.truncate(300 * 1024 * 1024)  # sparse: nothing is read, nothing allocated
    with pytest.raises(InputError, match="too large"):
        read_input(big, 256 * 1024 * 1024)


def test_recipe_with_a_word_for_rounds_fails_validate(tmp_path):
    from fieldcal.procedure.load import load_recipe
    from fieldcal.resources import shipped

    text = Path(shipped("procedures", "external-field.yaml")).read_text()
    assert "rounds: $rounds" in text
    bad = tmp_path / "r.yaml"
    bad.write_text(text.replace("rounds: $rounds", "rounds: three", 1))
    with pytest.raises(InputError) as err:
        load_recipe(bad)
    assert "rounds: expected an integer" in err.value.message
    assert err.value.context.startswith(f"{bad}:")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["rounds", "tol", "rms_tol", "max_tol", "points", "origin", "round_tol"]),
       value=st.one_of(st.text(max_size=8), st.integers(-5, 5), st.floats(), st.booleans(),
                       st.lists(st.integers(), max_size=3)))
def test_recipe_values_fail_at_load_or_not_at_all(tmp_path, key, value):
    """A recipe that loads has values of the types run needs."""
    from fieldcal.procedure.load import load_recipe
    from fieldcal.resources import shipped

    doc = yaml.safe_load(Path(shipped("procedures", "external-field.yaml")).read_text())
    for s in doc["steps"]:
        if key in s:
            s[key] = value
    p = tmp_path / "r.yaml"
    p.write_text(yaml.safe_dump(doc))
    try:
        loaded = load_recipe(p)
    except FieldcalError as exc:
        assert exc.exit_code == 2 and str(p) in str(exc)
        return
    from fieldcal.procedure.load import parameter_values, resolved_steps

    for s in resolved_steps(loaded, parameter_values(loaded)):
        if "rounds" in s:
            assert isinstance(s["rounds"], int) and s["rounds"] >= 1
        for k in ("tol", "rms_tol", "max_tol", "round_tol"):
            if k in s:
                assert isinstance(s[k], (int, float)) and not isinstance(s[k], bool)


TOKENS = [b"\x00", b"-1e309", b"9" * 5000, b"nan", b"&a", b"*a", b"? [a, b]", b"\xff", b"\"",
          b"\n" * 5, b",,", b";", b"\t", b"[]", b"{}", b"null", b": :"]
EDIT = st.tuples(st.sampled_from(["flip", "cut", "insert"]), st.integers(0, 10**6),
                 st.integers(0, 255), st.sampled_from(TOKENS))


def edited(data: bytes, edits) -> bytes:
    b = bytearray(data)
    for op, pos, val, tok in edits:
        i = pos % max(len(b), 1)
        if op == "flip" and b:
            b[i] ^= 1 << (val % 8)
        elif op == "cut":
            del b[i:i + 1 + val % 40]
        else:
            b[i:i] = tok
    return bytes(b)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(EDIT, min_size=1, max_size=5))
def test_mutated_manifests_never_crash(template, tmp_path, edits):
    from fieldcal.campaign.manifest import load_campaign
    from fieldcal.procedure.run import plan

    folder = tmp_path / "m"
    folder.mkdir(exist_ok=True)
    (folder / "campaign.yaml").write_bytes(edited((template / "campaign.yaml").read_bytes(), edits))
    try:
        plan(load_campaign(folder))
    except FieldcalError as exc:
        assert exc.exit_code == 2 and str(folder) in str(exc), exc


DISTANCES = (b"from,to,distance,sigma\nM1,M2,4000.0000,0.01\nM1,M3,3807.8866,0.01\n"
             b"M1,M4,3550.3521,0.01\nM2,M3,4301.1626,0.01\nM2,M4,3553.8711,0.01\n"
             b"M3,M4,3584.6897,0.01\n")


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(EDIT, min_size=1, max_size=5))
def test_mutated_distance_tables_never_crash(tmp_path, edits):
    from fieldcal.io.distances import read_distances

    p = tmp_path / "d.csv"
    p.write_bytes(edited(DISTANCES, edits))
    try:
        read_distances(str(p))
    except FieldcalError as exc:
        assert exc.exit_code == 2 and str(p) in str(exc), exc


@pytest.mark.parametrize("text, opts, where", [
    ("// SpatialAnalyzer SA 2022.2.0624.7 ( x64 )\n// AXES = CARTESIAN: X Y Z (m)\n"
     "// Collection Group Point X Y Z\n\nA B C 1.0 2.0 3.0\nA B two words 1.0 2.0 3.0\n",
     {}, ":6"),
    ("garbage\nmore\n", {"format": "csv", "units": "mm"}, ""),
])
def test_import_errors_name_the_file_and_line(tmp_path, text, opts, where):
    from fieldcal.io import ImportOptions, read_export

    p = tmp_path / "e.txt"
    p.write_text(text)
    with pytest.raises(InputError) as err:
        read_export(str(p), ImportOptions(**opts))
    assert err.value.context == f"{p}{where}", err.value


def test_several_stations_error_names_the_files(tmp_path):
    from fieldcal.io import ImportOptions, read_export

    p = tmp_path / "two.csv"
    p.write_text("station,name,x,y,z\nS1,A,1,2,3\nS1,B,4,5,6\nS2,A,1,2,3\n")
    res = read_export(str(p), ImportOptions(units="mm"))
    with pytest.raises(InputError, match="holds 2 stations") as err:
        res.pointset()
    assert err.value.context == str(p)
