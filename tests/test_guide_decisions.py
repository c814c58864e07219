"""Decisions after a failed tolerance (engine hook ``on_failure``) and the guided data entry.

A simulated blunder (ERS1 bumped in round 2 at the inside station of method 1) makes the
station best fit fail. Exclude, accept and remeasure are kept in the store so that
``fieldcal run`` afterwards sees exactly what the guided session decided.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from campaign_helpers import make_campaign, seed_site, with_station

from fieldcal.app.campaigns import run
from fieldcal.campaign.batch_operator import BatchOperator, import_export
from fieldcal.store import Store

EXE = [sys.executable, "-m", "fieldcal"]
PROC = "inner-field-multipoint"


@pytest.fixture(scope="module")
def bumped(tmp_path_factory) -> Path:
    site = with_station(seed_site(), PROC, "IN", bad_round=2)
    return make_campaign(tmp_path_factory.mktemp("bumped"), site, "pristine")


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    return make_campaign(tmp_path_factory.mktemp("clean"), seed_site(), "pristine")


def copy(src: Path, tmp: Path, name: str = "camp") -> Path:
    shutil.copytree(src, tmp / name)
    return tmp / name


def scripted(decisions, corrected: Path | None = None):
    class Scripted(BatchOperator):
        asked: list = []

        def on_failure(self, ctx, step, report):
            Scripted.asked.append(step["id"])
            return decisions.pop(0) if decisions else None

        def measurements(self, ctx, step, points, rounds):
            if corrected is not None and self.store.imports(procedure=ctx.procedure, station=step["station"],
                                                            include_superseded=True) and \
                    not self.store.imports(procedure=ctx.procedure, station=step["station"]):
                data = self._data(ctx, step["station"])
                for rel in data.exports:  # the remeasured rounds
                    import_export(self.store, corrected, rel, ctx.procedure, step["station"], data, self.actor, "",
                                  reimport=True)
            return super().measurements(ctx, step, points, rounds)
    return Scripted


def outcome(rep, step_id, proc=PROC):
    return next(s for s in rep.steps if s.procedure == proc and s.id == step_id)


def test_without_decisions_the_batch_run_is_unchanged(bumped, tmp_path):
    rep = run(copy(bumped, tmp_path))
    assert outcome(rep, "locate-in").outcome == "fail"
    assert "excluded" not in rep.details[PROC]["locate-in"]


def test_exclude_a_point_is_seen_by_fieldcal_run(bumped, tmp_path):
    folder = copy(bumped, tmp_path)
    op = scripted([{"action": "exclude", "point": "ERS1", "reason": "ERS1 bumped in round 2"}])
    rep = run(folder, operator_factory=op)
    loc = outcome(rep, "locate-in")
    assert loc.outcome != "fail" and "excluded: ERS1" in loc.message
    assert rep.details[PROC]["locate-in"]["excluded"] == ["ERS1"]
    again = run(folder)  # batch: the exclusion is in the store, every step is reused
    assert all(s.reused for s in again.steps)
    assert again.fields == rep.fields
    with Store.open(folder / "fieldcal.db") as st:
        assert st.meta_get(f"exclude/{PROC}/locate-in") == {"ERS1": "ERS1 bumped in round 2"}
        assert any(e.action == "decision" and e.detail["action"] == "exclude" for e in st.audit_entries())


def test_accept_with_a_reason_is_a_deviation(bumped, tmp_path):
    folder = copy(bumped, tmp_path)
    op = scripted([{"action": "accept", "reason": "known blunder, QA informed"}])
    rep = run(folder, operator_factory=op)
    loc = outcome(rep, "locate-in")
    assert loc.outcome == "fail" and "accepted as a deviation by batch: known blunder" in loc.message
    assert rep.details[PROC]["locate-in"]["deviation"]["reason"] == "known blunder, QA informed"
    op2 = scripted([])
    again = run(folder, operator_factory=op2)
    assert op2.asked == [] and all(s.reused for s in again.steps)  # not asked again


def test_remeasure_supersedes_and_measures_again(bumped, clean, tmp_path):
    folder = copy(bumped, tmp_path)
    op = scripted([{"action": "remeasure", "reason": "ERS1 bumped"}], corrected=clean)
    rep = run(folder, operator_factory=op)
    assert outcome(rep, "locate-in").outcome != "fail"
    assert [s.id for s in rep.steps if s.procedure == PROC] == ["setup-in", "measure-in", "locate-in",
                                                                "average-in", "publish-inner"]
    ref = run(copy(clean, tmp_path, "ref"))
    assert rep.fields == ref.fields
    with Store.open(folder / "fieldcal.db") as st:
        old = [i for i in st.imports(procedure=PROC, station="IN", include_superseded=True) if i.superseded_by]
        assert len(old) == 3 and {i.supersede_reason for i in old} == {"ERS1 bumped"}
    assert all(s.reused for s in run(folder).steps)  # batch keeps the remeasured data


def test_stop_decision_stops_the_run(bumped, tmp_path):
    from fieldcal.procedure.decisions import RunStopped

    with pytest.raises(RunStopped):
        run(copy(bumped, tmp_path), operator_factory=scripted([{"action": "stop"}]))


def _guide(folder: Path, answers: str, tmp: Path):
    env = {"NO_COLOR": "1", "PATH": "/usr/bin:/bin", "XDG_CONFIG_HOME": str(tmp / "cfg"), "HOME": str(tmp)}
    return subprocess.run(EXE + ["guide", str(folder)], input=answers, text=True, capture_output=True,
                          env=env, timeout=60)


def test_guided_exclusion_with_reason(bumped, tmp_path):
    folder = copy(bumped, tmp_path)
    # setup, level, 3 exports (external); setup, 3 exports (multipoint); the rounds repeat badly:
    # the remeasure offered at the station is declined (n) -> locate-in fails; exclude the point
    # suggested (Enter), as the evidence names it
    answers = "\n" * 9 + "n\ne\n\nERS1 knocked during round 2\n"
    r = _guide(folder, answers, tmp_path)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert re.search(r"repeatability so far: 0\.3\d{3} mm at ERS1 ! over the tolerance 0.1 mm", out)
    assert "Round 2 is over the tolerance at ERS1: remeasure it now, at station IN? (Y/n) [y]: n" in out
    assert "FAILED: inner-field-multipoint: Locate the inside station" in out
    assert "Why it matters: the station cannot be placed on the field" in out
    assert re.search(r"Evidence: ERS1 has a residual of 0\.3\d{3} mm in the fit of round 2 \(max tolerance 0.1 mm\)",
                     out)
    assert re.search(r"suggested: ERS1, because ERS1 has a residual of 0\.3\d{3} mm", out)
    assert re.search(r"(PASS|WARN): locate-in: located on external.*excluded: ERS1", out)
    assert "Stopped at inner-field-multipoint" not in out
    assert all(s.reused for s in run(folder).steps if s.procedure == PROC)


def test_piped_invalid_answer_stops_with_exit_2_naming_the_line(bumped, tmp_path):
    folder = copy(bumped, tmp_path)
    r = _guide(folder, "\n" * 9 + "n\nx\ne\n\nlater answers are not eaten\n", tmp_path)
    assert r.returncode == 2, r.stdout[-2000:]
    assert r.stderr.startswith("error: standard input line 11: 'x' is not an answer to 'Decision (r/e/a/s)'")
    with Store.open(folder / "fieldcal.db") as st:
        stop = [e for e in st.audit_entries() if e.action == "guide_stop"][-1]
        assert "refused scripted answer" in stop.detail["reason"] and stop.detail["step"] == "locate-in"
        assert not any("later answers" in str(e.detail.get("answer")) for e in st.audit_entries())
    # it resumes at the failed step: the decision is asked again
    r = _guide(folder, "e\n\nERS1 knocked during round 2\n", tmp_path)
    assert r.returncode == 0, r.stderr
    assert re.search(r"(PASS|WARN): locate-in: located on external.*excluded: ERS1", r.stdout)


def test_guided_rename_by_order_and_typed_point(clean, tmp_path):
    folder = copy(clean, tmp_path)
    src = (folder / "exports" / "external-field-out-r1.txt").read_text()
    names = ["TB1", "TB2", "ERS1", "ERS2", "ERS3", "ERS4"]
    for i, n in enumerate(names):
        src = src.replace(f",  {n},", f",  Point {29 + i},")
    (tmp_path / "renamed.txt").write_text(src)
    r2 = (folder / "exports" / "external-field-out-r2.txt").read_text()
    line = next(ln for ln in r2.splitlines() if ",  ERS3," in ln)
    (tmp_path / "r2-no-ers3.txt").write_text(r2.replace(line + "\n", ""))
    x, y, z = [v.strip() for v in line.split(",")[3:6]]
    answers = f"\n\n{tmp_path / 'renamed.txt'}\ny\n{tmp_path / 'r2-no-ers3.txt'}\nERS3 {x} {y} {z}\n"
    r = _guide(folder, answers, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "rename Point 29 -> TB1, Point 30 -> TB2, Point 31 -> ERS1" in r.stdout and "(by order)?" in r.stdout
    assert "still missing: R2: ERS3; R3: all" in r.stdout
    assert "typed ERS3 stored in round 2" in r.stdout
    with Store.open(folder / "fieldcal.db") as st:
        typed = [i for i in st.imports() if i.fmt == "typed"]
        assert len(typed) == 1 and typed[0].round == 2
        raw = st.get_raw_file(typed[0].raw_sha256).decode()
        assert "typed by operator demo" in raw and f"ERS3,{float(x)!r}" in raw
        obs = st.observations(import_id=typed[0].id)[0]
        assert obs.comment == "typed by operator" and obs.point == "ERS3"


M3 = "inner-field-two-station"


@pytest.fixture(scope="module")
def m3_bumped(tmp_path_factory) -> Path:
    # round 3 of station B of method 3 has ERS5 0.3 mm off: transfer-a-to-b and average-b fail
    site = with_station(seed_site(seed=6), M3, "B", bad_round=3, bad_offset_mm=0.3)
    return make_campaign(tmp_path_factory.mktemp("m3"), site, "pristine")


@pytest.fixture(scope="module")
def m3_clean(tmp_path_factory) -> Path:
    return make_campaign(tmp_path_factory.mktemp("m3c"), seed_site(seed=6), "pristine")


# 19 Enter: every setup, level and default export up to round 3 of station B (all procedures
# before method 3, then station A and B); then the remeasure offered at B is declined (n)
TO_M3_FAILURE = "\n" * 19 + "n\n"


def test_method3_remeasure_at_the_failed_station_keeps_a_and_asks_again_about_the_exclusion(
        m3_bumped, m3_clean, tmp_path):
    folder = copy(m3_bumped, tmp_path)
    assert not (folder / "fieldcal.db").exists()          # a fresh campaign: all from the guide
    clean = [m3_clean / "exports" / f"inner-field-two-station-b-r{k}.xyz" for k in (1, 2, 3)]
    answers = (TO_M3_FAILURE
               + "e\n\nERS5 knocked in round 3\n"   # transfer fails: exclude the suggested point
               + "r\n\nn\n\n"                        # average-b fails: remeasure at B, drop the exclusion
               + "".join(f"{p}\n" for p in clean))  # new rounds at B
    r = _guide(folder, answers, tmp_path)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert re.search(r"suggested: ERS5, because round 3 of ERS5 at station B deviates 0\.[12]\d{3} mm from its mean",
                     out)
    assert "[r]emeasure at station B (new rounds there; other stations kept)" in out
    assert "Remeasure at which station (A/B) [B]: " in out
    assert "ERS5 is excluded from transfer-a-to-b (ERS5 knocked in round 3): the new rounds may make" in out
    assert "Keep ERS5 excluded from transfer-a-to-b? (y/N) [n]: n" in out
    after = out[out.index("Reason for remeasuring"):]
    assert "Measure the inner ERS points and TB2 from B" in after
    assert "Measure the inner ERS points and TB1 from A" not in after     # not sent back to A
    assert re.search(r"PASS: transfer-a-to-b: measure-a located in measure-b on ERS5, ERS6, ERS7, ERS8", after)
    assert "excluded: ERS5" not in after
    with Store.open(folder / "fieldcal.db") as st:
        a = st.imports(procedure=M3, station="A", include_superseded=True)
        assert len(a) == 1 and a[0].superseded_by is None                # station A's data kept
        b_old = [i for i in st.imports(procedure=M3, station="B", include_superseded=True) if i.superseded_by]
        assert len(b_old) == 3
        assert st.meta_get(f"exclude/{M3}/transfer-a-to-b") == {}
        assert any(e.action == "exclusion_withdrawn" for e in st.audit_entries())
    ref = run(copy(m3_clean, tmp_path, "ref"))
    with Store.open(folder / "fieldcal.db") as st:
        assert st.field("inner/two-station") == ref.fields["inner/two-station"]


def test_an_accepted_deviation_carries_and_the_verdict_says_so(m3_bumped, tmp_path):
    folder = copy(m3_bumped, tmp_path)
    answers = TO_M3_FAILURE + "a\nERS5 knocked in round 3, agreed with QA\n" + "\n" * 8 + "n\n"
    r = _guide(folder, answers, tmp_path)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert out.count("Decision (") == 1                                  # one decision for one cause
    # the consistency check carries it too when the bump moves the check points past its tolerance
    assert re.search(r"Deviation accepted: inner-field-two-station: transfer-a-to-b: ERS5 knocked in round 3, "
                     r"agreed with QA \(demo\); carried by average-b, publish-inner(, consistency)?\n", out)
    assert "Overall: WARN with 1 accepted deviation" in out   # the seed hall's outside fits warn
    rep = run(folder)                                        # fieldcal run states the same verdict
    assert all(s.reused for s in rep.steps) and rep.verdict.text == "WARN with 1 accepted deviation"
    assert rep.outcome == "warn" and rep.to_json()["accepted_deviations"] == 1
    dev = rep.details[M3]["average-b"]["deviation"]
    assert dev["carried_from"] == "transfer-a-to-b" and dev["accepted_reason"].startswith("ERS5 knocked")
    # the report states the same verdict, under the same rule
    from openpyxl import load_workbook

    from fieldcal.procedure.verdict import RULE
    from fieldcal.report.writer import write_report

    res = write_report(folder, tmp_path / "r.xlsx")
    assert res.verdict == "warn" and res.verdict_text == "WARN with 1 accepted deviation"
    cells = {r[0]: r[1] for r in load_workbook(tmp_path / "r.xlsx")["Summary"].iter_rows(values_only=True)
             if r and len(r) > 1}
    assert cells["Overall verdict"] == "WARN with 1 accepted deviation" and cells["Verdict rule"] == RULE
