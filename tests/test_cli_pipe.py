"""Output that survives a pipe: full values when stdout is not a terminal, a closed pipe is not a
failed check, and `campaign status` states the verdict and the coordinates."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.campaign_helpers import make_campaign, seed_site

EXE = [sys.executable, "-m", "fieldcal"]


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    folder = make_campaign(tmp_path_factory.mktemp("pipe"), seed_site(seed=6))
    env = {**os.environ, "NO_COLOR": "1", "COLUMNS": "80"}
    p = subprocess.run(EXE + ["run", str(folder)], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    return folder, env, p.stdout


def test_piped_output_is_not_cut_to_80_columns(done):
    folder, env, out = done
    assert "…" not in out
    # identifiers and numbers whole, on one line
    assert "inner-field-two-point-level" in out and "station-self-calibrat" not in out.replace(
        "station-self-calibration", "")
    assert any("inner/two-point-level" in ln and "ERS5" in ln and "484.8" in ln for ln in out.splitlines())
    status = subprocess.run(EXE + ["campaign", "status", str(folder)], capture_output=True, text=True, env=env,
                            timeout=120).stdout
    assert "…" not in status
    assert any("inner-field-two-point-level" in ln and "frame-in" in ln for ln in status.splitlines())


def test_status_has_the_verdict_and_the_coordinates(done):
    folder, env, _ = done
    p = subprocess.run(EXE + ["campaign", "status", str(folder)], capture_output=True, text=True, env=env,
                       timeout=120)
    lines = p.stdout.splitlines()
    assert lines[-1] == "overall: WARN"      # the seed hall's outside fits warn (containment)
    assert any(ln.split("│")[2:4] and "ERS1" in ln and "2021.4" in ln for ln in lines)
    j = json.loads(subprocess.run(EXE + ["campaign", "status", str(folder), "--json"], capture_output=True,
                                  text=True, env=env, timeout=120).stdout)
    assert j["verdict"] == "WARN" and j["outcome"] == "warn" and j["accepted_deviations"] == 0
    assert set(j["coordinates"]) == set(j["fields"]) and len(j["coordinates"]["external"]["ERS1"]) == 3
    assert j["fields"]["external"] == 4      # the counts stay as they were


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX pipes")
def test_a_closed_pipe_is_not_a_failed_check(done):
    folder, env, _ = done
    for args in (["run", str(folder)], ["campaign", "status", str(folder)], ["run", str(folder), "--json"]):
        p = subprocess.Popen(EXE + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        first = p.stdout.readline()     # `| head -1`: read one line, then close the pipe
        p.stdout.close()
        err = p.stderr.read().decode()
        assert p.wait(timeout=300) == 0 and first, (args, err)
        assert "Traceback" not in err and "internal error" not in err and "Broken pipe" not in err


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX pipes")
@pytest.mark.parametrize("args", [["procedures", "validate", "procedures/external-field.yaml"],
                                  ["campaign", "verify", "{folder}"]])
def test_a_pipe_closed_before_the_first_line_is_not_a_failed_check(done, args):
    # the reader is gone before anything is written (`| true`): typer.echo meets EPIPE at once
    import pathlib

    folder, env, _ = done
    root = pathlib.Path(__file__).resolve().parents[1]
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run(EXE + [a.format(folder=folder) for a in args], stdout=w, stderr=subprocess.PIPE,
                           env=env, cwd=root, timeout=300)
    finally:
        os.close(w)
    err = p.stderr.decode()
    assert p.returncode == 0, err
    assert "Traceback" not in err and "internal error" not in err


@pytest.fixture(scope="module")
def tampered(done, tmp_path_factory):
    import shutil
    import sqlite3

    folder, env, _ = done
    bad = tmp_path_factory.mktemp("tampered") / "c"
    shutil.copytree(folder, bad)
    con = sqlite3.connect(bad / "fieldcal.db")
    con.execute("DROP TRIGGER observations_no_update")
    con.commit()
    con.close()
    return bad, env


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX pipes")
@pytest.mark.parametrize("extra", [[], ["--json"]])
def test_a_failed_verification_exits_1_through_a_closed_pipe(tampered, extra):
    bad, env = tampered
    full = subprocess.run(EXE + ["campaign", "verify", str(bad), *extra], capture_output=True, text=True, env=env,
                          timeout=120)
    assert full.returncode == 1 and "observations_no_update" in full.stdout + full.stderr
    # closed before the first line (`| true`) and after one line (`| head -1`)
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run(EXE + ["campaign", "verify", str(bad), *extra], stdout=w, stderr=subprocess.PIPE,
                           env=env, timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 1 and b"Traceback" not in p.stderr, p.stderr
    p = subprocess.Popen(EXE + ["campaign", "verify", str(bad), *extra], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=env)
    p.stdout.readline()
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 1 and "Traceback" not in err and "Broken pipe" not in err, err
