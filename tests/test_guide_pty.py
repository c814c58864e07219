"""`fieldcal guide` driven as a real terminal program through a pseudo-terminal (pexpect).

A full simulated campaign from the first step to the signed report, exports given by path,
by default (campaign.yaml) and through a watch folder; a session SIGKILLed in the middle of
steps and resumed, whose results equal an uninterrupted session's and ``fieldcal run``'s; and
wrong answers at every prompt, each answered by a clear message and the same prompt again.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pexpect = pytest.importorskip("pexpect")

from campaign_helpers import make_campaign, seed_site  # noqa: E402

from fieldcal.store import Store  # noqa: E402

EXE = [sys.executable, "-m", "fieldcal"]
PASSPHRASE = "correct horse battery staple"
# what the guide asks (prompt texts come from input(), unstyled, so they match in rich mode too)
SETUP, LEVEL, ROUND = r"Set up\? Press Enter", r"Level reading", r"Round (\d+): export file"
DECISION, REPORT, SIGN = r"Decision \(", r"Write the report now\?", r"Sign it now\?"
KEY, MEANING, PASS = r"Signing key", r"Meaning of the signature", r"Passphrase of key"


def _env(tmp: Path, plain: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NO_COLOR", "COLUMNS", "LINES")}
    env.update(TERM="xterm-256color", XDG_CONFIG_HOME=str(tmp / "config"), PYTHONUNBUFFERED="1",
               FIELDCAL_CRASH_DIR=str(tmp))
    if plain:
        env["NO_COLOR"] = "1"
    return env


def W(pattern: str) -> str:
    """A pattern that also matches when the terminal (80 columns) wrapped the line at a space."""
    return pattern.replace(".*", r"[\s\S]*?").replace(" ", r"\s+")


def spawn(tmp: Path, *args, plain=False):
    child = pexpect.spawn(EXE[0], EXE[1:] + ["guide", *map(str, args)], env=_env(tmp, plain), cwd=str(tmp),
                          dimensions=(24, 80), encoding="utf-8", codec_errors="replace", timeout=120)
    child.logfile_read = open(tmp / f"session-{time.monotonic_ns()}.log", "w")
    return child


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    """The simulated seed hall (seed fixed), kept pristine: tests copy it."""
    return make_campaign(tmp_path_factory.mktemp("sim"), seed_site(), "pristine")


def copy(campaign: Path, tmp: Path, name: str) -> Path:
    dst = tmp / name
    shutil.copytree(campaign, dst)
    return dst


def results(folder: Path) -> tuple[dict, dict]:
    """(fields, {(procedure, step): (outcome, values without import ids)}) from the store."""
    with Store.open(folder / "fieldcal.db") as st:
        steps = {}
        for r in st.step_runs():
            values = {k: v for k, v in r.result.items() if k != "imports"}
            steps[(r.procedure, r.step_id)] = (r.outcome, values)
        return st.fields(), steps


def batch_results(campaign: Path, tmp: Path) -> tuple[dict, dict]:
    ref = copy(campaign, tmp, "batch")
    subprocess.run(EXE + ["run", str(ref)], check=True, capture_output=True)
    return results(ref)


def drive(child, answers: dict, until: str, watch_drops=None, limit: int = 200):
    """Answer prompts by pattern until ``until`` matches; ``watch_drops`` (round -> callable) is
    called instead of answering a measure prompt for that round (the file goes to the watch folder)."""
    patterns = [until, SETUP, LEVEL, ROUND, DECISION, r"Traceback", pexpect.EOF]
    for _ in range(limit):
        i = child.expect(patterns)
        if i == 0:
            return
        assert i not in (5, 6), f"unexpected {'traceback' if i == 5 else 'end'}: {child.before[-2000:]}"
        key = patterns[i]
        if key == ROUND and watch_drops:
            drop = watch_drops.pop(0) if watch_drops else None
            if drop is not None:
                drop()
                continue
        child.sendline(answers.get(key, ""))
    raise AssertionError("too many prompts")


def test_full_campaign_to_signed_report(campaign, tmp_path):
    from fieldcal.report import keys

    folder = copy(campaign, tmp_path, "camp")
    watch = tmp_path / "watch"
    watch.mkdir()
    keys.new_key("demo", "Demo Operator", PASSPHRASE, key_dir=tmp_path / "config" / "fieldcal" / "keys")
    ex = folder / "exports"
    child = spawn(tmp_path, folder, "--watch", watch)
    child.expect("Starting campaign DEMO-SEED-HALL")
    child.expect(SETUP)
    child.sendline("")
    child.expect(r"Level reading: TX TY UNIT, levelled or up UX UY UZ \[campaign\.yaml\]: ")  # one line
    child.sendline("levelled")
    child.expect(ROUND)
    assert child.match.group(1) == "1"
    child.sendline(str(ex / "external-field-out-r1.txt"))           # by path
    child.expect(ROUND)
    assert child.match.group(1) == "2"
    shutil.copy(ex / "external-field-out-r2.txt", watch / "r2.tmp")  # written, then renamed, as trackers do
    os.rename(watch / "r2.tmp", watch / "out-r2.txt")
    child.expect(r"read out-r2\.txt")                                # through the watch folder
    child.expect(ROUND)
    assert child.match.group(1) == "3"
    child.sendline("")                                               # campaign.yaml's next export
    # the rest of the campaign: defaults, with two more files through the watch folder
    drops = [None, lambda: shutil.copy(ex / "inner-field-multipoint-in-r2.txt", watch / "in-r2.txt")]
    drive(child, {LEVEL: ""}, REPORT, watch_drops=drops)
    child.sendline("y")
    child.expect(SIGN)
    child.sendline("y")
    child.expect(KEY)
    child.sendline("")
    child.expect(MEANING)
    child.sendline("")
    child.expect(PASS)
    child.sendline("wrong passphrase")
    child.expect("wrong passphrase for key demo")
    child.expect(PASS)
    child.sendline(PASSPHRASE)
    child.expect(r"Signed \(prepared\)")
    child.expect(pexpect.EOF)
    child.close()
    assert child.exitstatus == 0
    sigs = list((folder / "reports").glob("*.sig.json"))
    assert len(sigs) == 1 and sigs[0].with_name(sigs[0].name[:-len(".sig.json")]).is_file()
    with Store.open(folder / "fieldcal.db") as st:
        actions = [e.action for e in st.audit_entries()]
        answers = [e.detail for e in st.audit_entries() if e.action == "guide_answer"]
        assert {"guide_session", "report_written", "report_signed"} <= set(actions)
        assert any(a["answer"] == "levelled" and a["step"] == "level-out" for a in answers)
        assert not any(PASSPHRASE in str(a) or "wrong passphrase" in str(a) for a in answers)
        end = [a for a in answers if a["prompt"].startswith(("Write the report", "Sign it", "Signing key"))]
        assert len(end) == 3 and all(a == {**a, "context": "campaign end"} and "step" not in a for a in end)
        assert not st.verify()
    assert results(folder) == batch_results(campaign, tmp_path)


def test_kill_in_a_step_and_resume(campaign, tmp_path):
    folder = copy(campaign, tmp_path, "camp")
    ex = folder / "exports"
    child = spawn(tmp_path, folder, plain=True)
    child.expect(SETUP)
    child.sendline("")
    child.expect(LEVEL)
    child.sendline("")
    child.expect(ROUND)
    child.sendline(str(ex / "external-field-out-r1.txt"))
    child.expect(ROUND)
    child.sendline("exports/external-field-out-r2.txt")
    child.expect(ROUND)                              # round 3 asked: import 2 is acknowledged
    assert child.match.group(1) == "3"
    child.kill(signal.SIGKILL)
    child.close()

    child = spawn(tmp_path, folder, plain=True)
    child.expect(W(r"Resuming campaign DEMO-SEED-HALL where it stopped: 2 of 33 steps done; next: "
                   r"external-field: .*\[measure-out\]; station OUT: 2 import\(s\) kept, 2 of 3 rounds complete"
                   r" \(the last session ended without a clean stop: killed or lost\)"))
    child.expect(ROUND)
    assert child.match.group(1) == "3"
    child.sendline("")
    drive(child, {}, r"\[12/33\] inner-field-two-point-level")     # on to a later station
    child.expect(SETUP)
    child.sendline("")
    child.expect(LEVEL)
    child.kill(signal.SIGKILL)                       # killed at a prompt of another procedure
    child.close()

    child = spawn(tmp_path, folder, plain=True)
    child.expect(W(r"Resuming campaign .*: 12 of 33 steps done; next: inner-field-two-point-level: Level"))
    drive(child, {}, REPORT)
    child.sendline("n")
    child.expect(pexpect.EOF)
    child.close()
    assert child.exitstatus == 0
    with Store.open(folder / "fieldcal.db") as st:
        assert not st.verify()
        assert len(st.imports()) == 15
    killed = results(folder)

    # an uninterrupted session, answers piped in (no tty), and `fieldcal run`
    other = copy(campaign, tmp_path, "uninterrupted")
    r = subprocess.run(EXE + ["guide", str(other)], input="\n" * 25 + "n\n", text=True, capture_output=True,
                       env=_env(tmp_path, plain=True), timeout=60)
    assert r.returncode == 0, r.stderr
    assert "Overall: " in r.stdout and "No report written" in r.stdout
    assert killed == results(other) == batch_results(campaign, tmp_path)


def test_wrong_answers_get_a_message_and_the_same_prompt(campaign, tmp_path):
    folder = copy(campaign, tmp_path, "camp")
    (tmp_path / "garbage.txt").write_text("hello world\nthis is no export\n")
    (tmp_path / "photo.png").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00garbage")
    other = tmp_path / "other-station.txt"                        # an export with none of the step's points
    other.write_text("// AXES = CARTESIAN: X,  Y,  Z (mm)\n// Collection,  Group,  Point,  X,  Y,  Z\n"
                     "SIM, r1, P1, 1.0, 2.0, 3.0\nSIM, r1, P2, 4.0, 5.0, 6.5\nSIM, r1, P3, 7.0, 8.5, 9.0\n")
    child = spawn(tmp_path, folder, plain=True)

    def wrong(answer, message, prompt):
        child.sendline(answer)
        child.expect(W(message))
        child.expect(prompt)

    child.expect(SETUP)
    child.sendline("")
    child.expect(LEVEL)
    wrong("abc", r"give two tilt angles", LEVEL)
    wrong("0.1 x mrad", r"'x' is not a number", LEVEL)
    wrong("3 4 furlong", r"unknown angle unit 'furlong'", LEVEL)
    wrong("90 0 deg", r"beyond the compensator range", LEVEL)
    wrong("0.012 -0.004", r"have no unit", LEVEL)
    child.sendline("0.012 -0.004 mrad")
    child.expect(ROUND)
    wrong("no/such/file.txt", r"no such file: no/such/file\.txt", ROUND)
    wrong(str(tmp_path / "garbage.txt"), r"cannot tell the format", ROUND)
    wrong(str(tmp_path / "photo.png"), r"binary data", ROUND)
    wrong(str(other), r"none of the points in other-station\.txt", ROUND)
    wrong("ERS9 1 2 3", r"unknown point 'ERS9'", ROUND)
    wrong("ERS1 1.0 abc 3", r"'abc' is not a number", ROUND)
    wrong("ERS1 1.0 2.0", r"three coordinates", ROUND)
    wrong("undo", r"nothing to undo", ROUND)
    child.sendline("exports/external-field-out-r1.txt")
    child.expect(ROUND)
    wrong("exports/external-field-out-r1.txt", r"already imported for station OUT", ROUND)
    child.sendline("help")
    child.expect(W("type a missed point as NAME X Y Z"))
    child.expect(ROUND)
    child.sendline("status")
    child.expect(r"external-field\s+2/6\s+next measure-out")
    child.expect(ROUND)
    child.sendline("quit")
    child.expect(W(r"Stopped at external-field: measure-out \(quit by the operator\)"))
    child.expect(pexpect.EOF)
    child.close()
    assert child.exitstatus == 0
    child = spawn(tmp_path, folder, plain=True)      # Ctrl-C at a prompt: a clean stop, resumable
    child.expect(ROUND)
    child.sendintr()
    child.expect(W(r"\r\nInterrupted\. Everything acknowledged is in the store"))   # not on the prompt line
    child.expect(pexpect.EOF)
    child.close()
    assert child.exitstatus == 130
    log = "".join(p.read_text() for p in tmp_path.glob("session-*.log"))
    assert "Traceback" not in log and not list(tmp_path.glob("fieldcal-crash-*"))
    with Store.open(folder / "fieldcal.db") as st:
        refused = [e.detail for e in st.audit_entries() if e.action == "guide_refused"]
        assert len(refused) == 14 and all(a["message"] for a in refused)
        lv = st.levels("external-field", "OUT")
        assert lv.source == "tilts x 0.012 y -0.004 mrad"


def test_input_end_stops_cleanly_and_resumes(campaign, tmp_path):
    folder = copy(campaign, tmp_path, "camp")
    env = _env(tmp_path, plain=True)
    r = subprocess.run(EXE + ["guide", str(folder)], input="\n\n\n", text=True, capture_output=True, env=env,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert re.search(r"Stopped at external-field: measure-out \(the input ended\)", r.stdout)
    r = subprocess.run(EXE + ["guide", str(folder), "--plain"], input="", text=True, capture_output=True,
                       env=env, timeout=60)
    assert r.returncode == 0
    assert "1 import(s) kept, 1 of 3 rounds complete" in r.stdout
    assert "the last session stopped: the input ended" in r.stdout


def test_watch_folder_keeps_the_half_typed_line_and_takes_an_undone_file_dropped_again(campaign, tmp_path):
    folder = copy(campaign, tmp_path, "camp")
    ex = folder / "exports"
    watch = tmp_path / "watch"
    watch.mkdir()
    child = spawn(tmp_path, folder, "--watch", watch, plain=True)
    child.expect(SETUP)
    child.sendline("")
    child.expect(LEVEL)
    child.sendline("")
    child.expect(ROUND)
    child.send("exports/external-field-out-r")                     # half typed when a file comes in
    time.sleep(0.3)
    shutil.copy(ex / "external-field-out-r1.txt", watch / "a.txt")
    child.expect(r"read a\.txt")
    child.expect(r"Round 2: export file.*: exports/external-field-out-r")  # typed back into the prompt
    time.sleep(0.3)
    child.sendline("2.txt")
    child.expect(r"read external-field-out-r2\.txt")
    child.expect(ROUND)
    child.sendline("undo")
    child.expect(W(r"undid import #2"))
    child.expect(ROUND)
    assert child.match.group(1) == "2"
    shutil.copy(ex / "external-field-out-r2.txt", watch / "b.txt")
    child.expect(r"read b\.txt")
    child.expect(ROUND)
    child.sendline("undo")
    child.expect(W(r"undid import #3"))
    child.expect(ROUND)
    time.sleep(0.2)
    shutil.copy(ex / "external-field-out-r2.txt", watch / "b.txt")  # the undone file dropped again
    child.expect(r"read b\.txt")
    child.expect(ROUND)
    assert child.match.group(1) == "3"
    child.sendline("quit")
    child.expect(pexpect.EOF)
    child.close()
    child = spawn(tmp_path, folder, "--watch", watch, plain=True)   # files lying there since before
    child.expect(W(r"watch: a\.txt is already imported \(external-field: station OUT, import #1\): skipped"))
    child.expect(ROUND)
    child.sendline("quit")
    child.expect(pexpect.EOF)
    child.close()
    with Store.open(folder / "fieldcal.db") as st:
        assert [i.id for i in st.imports()] == [1, 4]
