"""Guided data entry, answers piped in (no tty): wrong files refused, units asked, rounds filled
in order, the completing import's summary, undo after a step computed, resume after a failed
step, the default export, SIGHUP, and the audit order."""

from __future__ import annotations

import io
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from campaign_helpers import make_campaign, seed_site

from fieldcal.store import Store

EXE = [sys.executable, "-m", "fieldcal"]
OUT = "external-field"


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return make_campaign(tmp_path_factory.mktemp("entry"), seed_site(), "pristine")


@pytest.fixture
def camp(pristine, tmp_path) -> Path:
    shutil.copytree(pristine, tmp_path / "camp")
    return tmp_path / "camp"


def env(tmp: Path) -> dict:
    return {"NO_COLOR": "1", "PATH": "/usr/bin:/bin", "XDG_CONFIG_HOME": str(tmp / "cfg"), "HOME": str(tmp)}


def guide(folder: Path, answers: str, tty: bool = False):
    """Run a session on the answers. Piped (no tty), a refused answer stops the session (exit 2);
    sessions that test refusals and the same prompt again type the answers at a terminal (a pty,
    wide enough that nothing wraps), ending with Ctrl-D."""
    if tty:
        return _guide_tty(folder, answers)
    r = subprocess.run(EXE + ["guide", str(folder)], input=answers, text=True, capture_output=True,
                       env=env(folder.parent), timeout=60)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    return r.stdout


def _guide_tty(folder: Path, answers: str) -> str:
    pexpect = pytest.importorskip("pexpect")
    child = pexpect.spawn(EXE[0], EXE[1:] + ["guide", str(folder)], env=env(folder.parent), cwd=str(folder.parent),
                          dimensions=(24, 2000), encoding="utf-8", codec_errors="replace", timeout=120)
    out = []
    for line in answers.splitlines():
        # one answer per prompt: wait for the prompt's ': ' at the end of the output
        child.expect(r": $")
        out.append(child.before + child.after)
        child.sendline(line)
    child.expect([r": $", pexpect.EOF])
    out.append(child.before + (child.after if isinstance(child.after, str) else ""))
    if child.isalive():
        child.sendeof()
        child.expect(pexpect.EOF)
        out.append(child.before)
    child.close()
    text = "".join(out).replace("\r\n", "\n")
    assert "Traceback" not in text
    return text


def sa_file(path: Path, src: Path, keep=None, drop=(), extra_line: bool = False) -> Path:
    """A SpatialAnalyzer export from ``src`` with only the points ``keep`` (or without ``drop``)."""
    out = []
    for ln in src.read_text().splitlines():
        parts = [p.strip() for p in ln.split(",")]
        if len(parts) >= 6 and not ln.startswith("//"):
            if (keep is not None and parts[2] not in keep) or parts[2] in drop:
                continue
        out.append(ln)
    path.write_text("\n".join(out) + ("\n\n" if extra_line else "\n"))
    return path


def rounds_of(folder: Path, procedure=OUT, station="OUT") -> dict:
    with Store.open(folder / "fieldcal.db") as st:
        out: dict = {}
        for o in st.observations(procedure=procedure, station=station):
            out.setdefault(o.round, []).append(o.point)
        return out


def test_another_steps_export_is_refused_with_the_same_prompt(camp):
    ex = "exports/"
    out = guide(camp, f"\n\n{ex}consistency-check-out.txt\n{ex}inner-field-two-station-b-r1.xyz\n", tty=True)
    assert re.search(r"error: consistency-check-out\.txt does not fit this step: it holds ERS1, .*; this step "
                     r"measures TB1, TB2, ERS1, ERS2, ERS3, ERS4 \(P1, P2, P3, P4 not measured here, TB1, TB2 "
                     r"missing\): nothing imported", out)
    assert re.search(r"error: inner-field-two-station-b-r1\.xyz does not fit this step: it holds ERS5, ERS6, ERS7, "
                     r"ERS8, TB2;", out)
    assert "ERS5 -> ERS4" not in out and "unknown names" not in out
    assert out.count("Round 1: export file") == 3
    assert rounds_of(camp) == {}


def test_units_are_asked_once_per_station(camp):
    for r in (1, 2):
        rows = [ln.split(",") for ln in (camp / "exports" / f"external-field-out-r{r}.txt").read_text().splitlines()
                if ln.startswith("SIM")]
        (camp / f"r{r}.csv").write_text("name,x,y,z\n" + "".join(f"{p[2].strip()},{p[3]},{p[4]},{p[5]}\n"
                                                                  for p in rows))
    out = guide(camp, "\n\nr1.csv\nfeet\nmm\nr2.csv\n", tty=True)
    assert "Units of r1.csv: mm, m or in?" in out
    assert "error: 'feet' is not a length unit: answer mm, m or in" in out
    assert "does not state its units (state the units" not in out
    assert "r1.csv read in mm; station OUT's next files that do not state their units are read in mm too" in out
    assert "r2.csv does not state its units: read in mm, as answered for station OUT earlier in this session" in out
    assert out.count("Units of") == 2       # asked once (and again after the wrong answer), not for r2.csv
    with Store.open(camp / "fieldcal.db") as st:
        assert [i.units for i in st.imports()] == ["mm", "mm"]
        entries = st.audit_entries()
        acts = [(e.action, e.detail.get("answer")) for e in entries if e.action in ("guide_answer", "import")]
        # every answer is in the trail before what it caused (the import)
        order = [acts.index(a) for a in (("guide_answer", "r1.csv"), ("guide_answer", "mm"), ("import", None))]
        assert order == sorted(order)


def test_rounds_fill_in_order_and_the_completing_import_is_shown(camp, tmp_path):
    ex = camp / "exports"
    r1copy = sa_file(tmp_path / "r1-copy.txt", ex / "external-field-out-r1.txt", extra_line=True)
    two = sa_file(tmp_path / "tb-only.txt", ex / "external-field-out-r3.txt", keep={"TB1", "TB2"})
    no_ers3 = sa_file(tmp_path / "r3-no-ers3.txt", ex / "external-field-out-r3.txt", drop={"ERS3"})
    ers3 = sa_file(tmp_path / "ers3.txt", ex / "external-field-out-r3.txt", keep={"ERS3"})
    answers = (f"\n\n{r1copy}\n"            # a file that is not the listed r1: round 1
               "TB1 -65.07 4887.31 1799.96\n"  # typed at 'Round 2': round 2
               "\n"                            # the offered r2 also has TB1: replace the typed value?
               "y\n"
               f"{two}\n"                      # TB1, TB2 only: refused (most points missing)
               f"{no_ers3}\n{ers3}\n"          # round 3 without ERS3, then ERS3 alone completes it
               "quit\n")
    out = guide(camp, answers, tty=True)
    assert "Round 2: export file, NAME X Y Z, undo [exports/external-field-out-r2.txt]" in out  # not r1 again
    assert "typed TB1 stored in round 2" in out
    assert "Round 2 already has TB1 typed by hand (import #2): replace with external-field-out-r2.txt's values?" in out
    assert re.search(r"read external-field-out-r2\.txt: .* -> round 2, import #3", out)
    assert "Round 3: export file, NAME X Y Z, undo [exports/external-field-out-r3.txt]" in out
    assert "error: tb-only.txt holds only TB1, TB2 of the 6 points of this step" in out
    assert re.search(r"read r3-no-ers3\.txt: .* -> round 3, import #4", out)
    assert "still missing: R3: ERS3" in out
    done = out.index("PASS: measure-out")
    assert re.search(r"read ers3\.txt: sa .*, mm, 1 points, 1 round\(s\) -> round 3, import #5", out[:done])
    assert "all rounds complete" in out[:done] and "repeatability so far" in out[out.index("read ers3.txt"):done]
    assert {k: sorted(v) for k, v in rounds_of(camp).items()} == {k: sorted(["TB1", "TB2", "ERS1", "ERS2", "ERS3",
                                                                              "ERS4"]) for k in (1, 2, 3)}
    with Store.open(camp / "fieldcal.db") as st:
        typed = [i for i in st.imports(include_superseded=True) if i.fmt == "typed"]
        assert typed[0].supersede_reason == "replaced by the values in external-field-out-r2.txt"


def test_undo_after_the_step_computed(camp):
    out = guide(camp, "\n\n\n\n\n" "foo\n" "undo\n" "exports/external-field-out-r3.txt\n" "quit\n", tty=True)
    assert "error: 'foo' is not an answer here: press Enter when the tracker is set up" in out
    assert ("undid import #3 (external-field-out-r3.txt) of external-field: station OUT; its record stays in the "
            "store. Back to external-field: measure-out: the steps from there on run again.") in out
    back = out[out.index("undid import #3"):]
    assert "Round 3: export file" in back and "PASS: average-out" in back and "(done earlier)" in back
    assert "PASS: average-out: 4 points" in back   # computed again, not reused
    with Store.open(camp / "fieldcal.db") as st:
        imps = st.imports(include_superseded=True)
        assert imps[2].supersede_reason == "undone by the operator (after measure-out computed)"
        assert len(st.imports()) == 3
    out = guide(camp, "undo\nquit\n", tty=True)     # a new session has nothing of its own to undo
    assert "error: nothing to undo: no import in this session yet" in out


def test_resume_after_a_failed_step_shows_it_again_and_accept_confirms(camp):
    ex = camp / "exports"
    text = (ex / "external-field-out-r1.txt").read_text()
    x = re.search(r"ERS1,  (-?[0-9.]+),", text).group(1)   # ERS1's x in round 1, 0.3 mm too large
    (camp / "bad-r1.txt").write_text(text.replace(f"ERS1,  {x},", f"ERS1,  {float(x) + 0.3:.6f},"))
    out = guide(camp, "\n\nbad-r1.txt\n\n\nn\nquit\n")
    assert re.search(r"repeatability so far: 0\.[12]\d{3} mm at ERS1 ! over the tolerance 0.05 mm", out)
    assert "Round 1 is over the tolerance at ERS1: remeasure it now, at station OUT? (Y/n) [y]: n" in out
    assert "Decision (r/a/s): quit" in out
    out = guide(camp, "")
    assert re.search(r"Resuming campaign DEMO-SEED-HALL where it stopped: 4 of 33 steps done; next: external-field: "
                     r"Outer ERS nominals \(mean of rounds\) \[average-out\] \(the last session stopped: quit by the "
                     r"operator\)\.", out)
    again = out[out.index("average-out: fail (done earlier)"):]
    assert "mean of rounds (mm)" in again and re.search(r"0\.[12]\d{3}!", again) and "FAILED: external-field" in again
    out = guide(camp, "a\nknown bump, QA informed\n")
    assert ("ACCEPTED as a deviation: average-out: known bump, QA informed (recorded by demo; in the audit trail "
            "and the report)") in out
    with Store.open(camp / "fieldcal.db") as st:
        sessions = [e for e in st.audit_entries() if e.action == "guide_session"]
        assert sessions[1].detail["next"] == {"procedure": OUT, "step": "average-out"}


def test_stop_reason_is_the_last_sessions_only(camp):
    from fieldcal.guide.session import last_stop

    with Store.open(camp / "fieldcal.db", create=True) as st:
        assert last_stop(st) is None
        st.audit("demo", "guide_session", {"event": "start"})
        st.audit("demo", "guide_stop", {"reason": "quit by the operator"})
        assert last_stop(st) == "quit by the operator"
        st.audit("demo", "guide_session", {"event": "resume"})   # then killed: no stop of its own
        assert last_stop(st) == ""


def test_sighup_stops_cleanly_and_is_recorded(camp):
    p = subprocess.Popen(EXE + ["guide", str(camp)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=env(camp.parent))
    p.stdin.write(b"\n\n")
    p.stdin.flush()
    buf, deadline = b"", time.monotonic() + 30
    while b"Round 1: export file" not in buf and time.monotonic() < deadline:
        if select.select([p.stdout], [], [], 1)[0]:
            buf += os.read(p.stdout.fileno(), 65536)
    assert b"Round 1: export file" in buf
    p.send_signal(signal.SIGHUP)
    rest, err = p.communicate(timeout=30)
    assert p.returncode == 129, err
    assert b"Traceback" not in err
    with Store.open(camp / "fieldcal.db") as st:
        stop = [e.detail for e in st.audit_entries() if e.action == "guide_stop"]
        assert stop == [{"procedure": OUT, "step": "measure-out", "reason": "the terminal closed (SIGHUP)"}]
    assert "(the last session stopped: the terminal closed (SIGHUP))" in guide(camp, "")


def test_watcher_knows_the_files_there_at_the_start(tmp_path):
    from fieldcal.guide.watch import Watcher

    w = tmp_path / "watch"
    w.mkdir()
    (w / "old.txt").write_text("there before")
    watcher = Watcher(w, settle=0.0)
    assert watcher.poll() == []
    assert [p.name for p in watcher.poll()] == ["old.txt"] and watcher.at_start(w / "old.txt")
    (w / "new.txt").write_text("dropped")
    watcher.poll()
    assert [p.name for p in watcher.poll()] == ["new.txt"] and not watcher.at_start(w / "new.txt")
    (w / "old.txt").write_text("dropped again")
    os.utime(w / "old.txt", ns=(1, 10**9))
    watcher.poll()
    assert [p.name for p in watcher.poll()] == ["old.txt"] and not watcher.at_start(w / "old.txt")


def test_screen_fits_80_columns():
    from fieldcal.guide.panels import Screen

    buf = io.StringIO()
    sc = Screen(False, file=buf)
    sc.console.width = 80
    title = "FAILED: inner-field-multipoint: Locate the inside station on the external field"
    sc.panel(title, ["why"], "fail", short="FAILED: locate-in")
    text = buf.getvalue()
    flat = " ".join(re.sub(r"[│╭╮╰╯─]", " ", text).split())
    assert "FAILED: locate-in" in text.splitlines()[0] and title in flat and "…" not in text
    assert all(len(ln) <= 80 for ln in text.splitlines())
    buf.truncate(0)
    sc._consistency({"methods": {"inner-field-multipoint": {"points": {"P1": {
        "mean_diff": [0.01, 0.02, 0.03], "max_diff": [0.05, 0.04, 0.03], "outcome": "pass"}}},
        "inner-field-two-station": {"points": {"P1": {
            "mean_diff": [0.01, 0.02, 0.03], "max_diff": [0.05, 0.04, 0.03], "outcome": "pass"}}}}})
    text = buf.getvalue()
    assert "methods: M1 inner-field-multipoint, M2 inner-field-two-station" in text and "inner-field-mu\n" not in text
    plain = io.StringIO()
    sc = Screen(True, file=plain, wrap=True)
    sc._width = lambda: 40
    sc.say("repeatability so far: 0.2419 mm at ERS1 ! over the tolerance 0.1 mm")
    lines = plain.getvalue().splitlines()
    assert lines == ["repeatability so far: 0.2419 mm at ERS1", "! over the tolerance 0.1 mm"]


def test_undo_at_the_report_offer_goes_back_to_the_last_measure_step(camp):
    out = guide(camp, "\n" * 25 + "undo\n")
    assert "Write the report now? (Y/n) [y]: undo" in out
    assert re.search(r"undid import #15 \(consistency-check-in-r3\.csv\) of consistency-check: station IN; .* Back "
                     r"to consistency-check: measure-in: the steps from there on run again\.", out)
    assert re.search(r"Round 3: export file, NAME X Y Z, undo: \nStopped at consistency-check: measure-in", out)


def test_piped_session_signs_with_the_passphrase_from_the_environment(pristine, tmp_path):
    from fieldcal.report import keys
    from fieldcal.report.verify import verify_report

    folder = tmp_path / "done"
    shutil.copytree(pristine, folder)
    done = subprocess.run(EXE + ["run", str(folder)], capture_output=True, env=env(tmp_path), timeout=300)
    assert done.returncode == 0
    keys.new_key("demo", "Demo Operator", "correct horse battery", key_dir=tmp_path / "cfg" / "fieldcal" / "keys")
    e = {**env(tmp_path), "FIELDCAL_PASSPHRASE": "correct horse battery"}
    # all steps done: write the report (y), sign it (y), key and meaning by default; no passphrase line
    r = subprocess.run(EXE + ["guide", str(folder)], input="y\ny\n\n\n", text=True, capture_output=True, env=e,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "Passphrase of key" not in r.stdout and re.search(r"Signed \(prepared\) by Demo Operator", r.stdout)
    report = next((folder / "reports").glob("*.xlsx"))
    assert verify_report(report).signatures[0].name == "Demo Operator"
    # a session that signs its report ends on a signed checkpoint of the audit head
    import json
    stmt = json.loads((folder / "fieldcal.db.checkpoints").read_text().splitlines()[-1])["statement"]
    with Store.open(folder / "fieldcal.db") as st:
        assert stmt["seq"] == st.audit_entries()[-1].seq and stmt["signer"] == "demo"
    # without it, piped: unsigned, and no answer line is read as a passphrase
    e.pop("FIELDCAL_PASSPHRASE")
    r = subprocess.run(EXE + ["guide", str(folder)], input="y\ny\n\n\n", text=True, capture_output=True, env=e,
                       timeout=300)
    assert "FIELDCAL_PASSPHRASE is not set: the report is written unsigned" in r.stdout


def test_session_with_checkpoint_key_signs_the_audit_head_when_it_ends(camp, tmp_path):
    import json

    from fieldcal.report import keys

    keys.new_key("op", "Night Operator", "correct horse battery", key_dir=tmp_path / "cfg" / "fieldcal" / "keys")
    e = {**env(camp.parent), "FIELDCAL_PASSPHRASE": "correct horse battery"}
    # the input ends at the first prompt: a stopped session is checkpointed too
    r = subprocess.run(EXE + ["guide", str(camp), "--checkpoint-key", "op"], input="", text=True,
                       capture_output=True, env=e, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = (camp / "fieldcal.db.checkpoints").read_text().splitlines()
    stmt = json.loads(lines[-1])["statement"]
    with Store.open(camp / "fieldcal.db") as st:
        last = st.audit_entries()[-1]
    assert (stmt["seq"], stmt["head"], stmt["signer"]) == (last.seq, last.hash, "op")
    assert last.action == "guide_stop" and f"Checkpoint: audit entry {last.seq} signed" in r.stdout
    v = subprocess.run(EXE + ["campaign", "verify", str(camp)], capture_output=True, text=True, env=e, timeout=120)
    assert v.returncode == 0 and "1 signed checkpoint(s)" in v.stdout, v.stdout + v.stderr
    # piped, without the passphrase: refused before the session starts (exit 2, one line)
    e.pop("FIELDCAL_PASSPHRASE")
    r = subprocess.run(EXE + ["guide", str(camp), "--checkpoint-key", "op"], input="", text=True,
                       capture_output=True, env=e, timeout=120)
    assert r.returncode == 2 and "FIELDCAL_PASSPHRASE is not set" in r.stderr and "Traceback" not in r.stderr


def test_a_closed_output_stops_the_session_cleanly_with_exit_0(camp):
    # `fieldcal guide DIR | head -1` with the reader gone before the first line: a recorded stop
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run(EXE + ["guide", str(camp)], stdin=subprocess.DEVNULL, stdout=w, stderr=subprocess.PIPE,
                           env=env(camp.parent), timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 0 and b"Traceback" not in p.stderr, p.stderr
    with Store.open(camp / "fieldcal.db") as st:
        actions = [e.action for e in st.audit_entries()]
    if "guide_session" in actions:  # the session had started: its stop is recorded
        assert actions[-1] == "guide_stop"
    # and the next session runs as if nothing happened
    out = guide(camp, "")
    assert "Stopped at" in out and "the input ended" in out
