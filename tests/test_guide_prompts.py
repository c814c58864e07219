"""Prompt parsers, the re-asking prompter, the watch folder and the station state of the guide."""

from __future__ import annotations

import io
import math
import os

import pytest

from fieldcal.errors import InputError
from fieldcal.guide import entry
from fieldcal.guide.prompts import EndOfInput, LineSource, Prompter, QuitRequested, parse_level, parse_yes_no
from fieldcal.guide.watch import Watcher


def test_level_forms_match_campaign_yaml_wording():
    assert parse_level("levelled") == ([0.0, 0.0, 1.0], "levelled station (tilt 0)")
    up, src = parse_level("0.012 -0.004 mrad")
    assert src == "tilts x 0.012 y -0.004 mrad" and math.isclose(sum(v * v for v in up), 1.0)
    assert parse_level("2 3 arcsec")[1] == "tilts x 2 y 3 arcsec"
    assert parse_level("up 0 0 2")[1] == "up vector"
    for bad, msg in [("1", "two tilt angles"), ("a b", "not a number"), ("1 2 parsec", "unknown angle unit"),
                     ("2 0 deg", "compensator range"), ("1 2", "no unit"), ("4.03 0 mrad", "compensator range"),
                     ("up 1 0 0", "more than 5 degrees"), ("nan 0", "finite")]:
        with pytest.raises(InputError, match=msg):
            parse_level(bad)


def test_typed_points():
    pts = ["TB1", "ERS1", "Point 7"]
    assert entry.parse_typed("ERS1 1 2.5 -3e2", pts) == ("ERS1", [1.0, 2.5, -300.0])
    assert entry.parse_typed("Point 7 1 2 3", pts) == ("Point 7", [1.0, 2.0, 3.0])
    assert entry.parse_typed("exports/out.txt", pts) is None
    for bad, msg in [("ERS1 1 2", "three coordinates"), ("ERS1 1 x 3", "'x' is not a number"),
                     ("ERS2 1 2 3", "did you mean ERS1"), ("ERS1 1 inf 3", "not a finite")]:
        with pytest.raises(InputError, match=msg):
            entry.parse_typed(bad, pts)


def test_suggestions_by_order_and_by_spelling():
    pts = ["TB1", "TB2", "ERS1"]
    assert entry.suggestions(["Point 29", "Point 30", "Point 31"], pts) == (
        {"Point 29": "TB1", "Point 30": "TB2", "Point 31": "ERS1"}, "by order")
    assert entry.suggestions(["TB1", "ers1"], pts) == ({"ers1": "ERS1"}, "similar name")
    assert entry.suggestions(pts, pts) == ({}, "")


def test_suggestions_are_one_to_one_and_never_by_number():
    pts = ["TB1", "TB2", "ERS1", "ERS2", "ERS3", "ERS4"]
    # station B's export at station OUT: ERS5..ERS8 are other points, not typos of ERS4
    assert entry.suggestions(["ERS5", "ERS6", "ERS7", "ERS8", "TB2"], pts)[0] == {}
    assert entry.suggestions(["ERS1", "ERS2", "ERS3", "ERS4", "P1", "P2", "P3", "P4"], pts)[0] == {}
    assert entry.suggestions(["ers1", "ERS-1", "TB1"], pts)[0] == {}          # never many-to-one
    assert entry.suggestions(["ers1", "ERS1"], pts)[0] == {}                 # never to a point present
    assert entry.suggestions(["ESR1", "tb 02", "ERS100"], pts + ["ERS10"])[0] == {"ESR1": "ERS1", "tb 02": "TB2"}
    # by order only when none of the names is a point of the step
    assert entry.suggestions(["TB2", "ERS5", "ERS6"], ["TB1", "ERS5", "ERS6"])[0] == {}


def test_station_state_rounds_missing_and_repeatability():
    st = entry.StationState(["A", "B"], 3, {1: {"A": [0, 0, 0], "B": [1, 1, 1]}, 2: {"A": [0.02, 0, 0]}})
    assert st.columns() == [1, 2, 3] and not st.complete
    assert st.missing() == {2: ["B"], 3: ["A", "B"]}
    assert st.next_round() == 2 and st.round_for("B") == 2   # typed points go to the round being prompted
    with pytest.raises(InputError, match="A is already measured in round 2"):
        st.round_for("A")
    st.rounds[2]["B"] = [1, 1, 1]
    assert st.next_round() == 3 and st.round_for("A") == 3
    gap = entry.StationState(["A", "B"], 2, {1: {"A": [0, 0, 0]}, 2: {"A": [0, 0, 0], "B": [0, 0, 0]}})
    assert gap.next_round() == 1 and gap.complete_rounds == [2] and not gap.complete
    assert st.repeatability() == pytest.approx((0.01, "A"))


def _prompter(text: str):
    r, w = os.pipe()
    os.write(w, text.encode())
    os.close(w)
    out, log = io.StringIO(), []
    src = LineSource(os.fdopen(r, "rb"), write=out.write, tty=False)
    said = []
    p = Prompter(src, lambda t, s="": said.append(t), lambda *a: log.append(a))
    return p, out, said, log


class _Typed:
    """Answers typed at a terminal (tty): a refused answer is asked again."""

    tty = True

    def __init__(self, lines, out):
        self.lines, self.out = list(lines), out

    def read(self, prompt, completer=None, poll=None):
        line = self.lines.pop(0)
        self.out.write(prompt + line + "\n")
        return line


def test_prompter_reasks_until_valid_and_audits_every_answer():
    out, log, said = io.StringIO(), [], []
    p = Prompter(_Typed(["maybe", "", "n"], out), lambda t, s="": said.append(t), lambda *a: log.append(a))
    assert p.yes_no("Go on?") is True           # Enter takes the default
    assert said == ["answer y or n, not 'maybe'"]
    # every answer is audited before it is acted on (None), a refused one again after (False)
    assert [(a[1], a[2]) for a in log] == [("maybe", None), ("maybe", False), ("", None)]
    assert log[2][3] == "default: y" and log[1][3] == "answer y or n, not 'maybe'"
    assert p.yes_no("Again?") is False
    assert "Go on? (Y/n) [y]: maybe" in out.getvalue()


def test_piped_refused_answer_stops_naming_its_line():
    from fieldcal.guide.prompts import ScriptedAnswerError

    p, out, said, log = _prompter("y\nmaybe\nn\n")
    assert p.yes_no("Go on?") is True
    with pytest.raises(ScriptedAnswerError, match=r"standard input line 2: 'maybe' is not an answer to "
                                                  r"'Go on\? \(Y/n\)': answer y or n") as exc:
        p.yes_no("Go on?")
    assert exc.value.exit_code == 2
    assert [(a[1], a[2]) for a in log][-1] == ("maybe", False)   # refused, in the audit trail


def test_prompter_quit_and_end_of_input():
    p, *_ = _prompter("quit\n")
    with pytest.raises(QuitRequested):
        p.ask("Q", str)
    p, *_ = _prompter("")
    with pytest.raises(EndOfInput):
        p.ask("Q", str)


def test_watcher_reports_stable_files_once(tmp_path):
    w = Watcher(tmp_path, settle=0.0)
    (tmp_path / "a.txt").write_text("1")
    (tmp_path / "b.part").write_text("partial")
    (tmp_path / ".hidden").write_text("x")
    assert w.poll() == []                       # seen once: maybe still being written
    assert [p.name for p in w.poll()] == ["a.txt"]
    assert w.poll() == []                       # reported once
    (tmp_path / "a.txt").write_text("12")
    os.utime(tmp_path / "a.txt", ns=(1, 10**9))
    assert w.poll() == [] and [p.name for p in w.poll()] == ["a.txt"]  # changed, then stable again
    with pytest.raises(InputError, match="does not exist"):
        Watcher(tmp_path / "nope")


def test_watcher_waits_until_a_file_has_settled(tmp_path):
    now = [100.0]
    w = Watcher(tmp_path, settle=2.0, clock=lambda: now[0])
    f = tmp_path / "r1.txt"
    f.write_text("// SA header\nhalf a li")            # the writer pauses here
    assert w.poll() == []
    now[0] += 1.0
    assert w.poll() == []                              # unchanged for 1 s: not yet
    with f.open("a") as fh:
        fh.write("ne\nthe rest\n")                    # it goes on writing
    os.utime(f, ns=(1, 2 * 10**9))
    now[0] += 1.5
    assert w.poll() == []                              # changed: the clock starts again
    now[0] += 1.5
    assert w.poll() == []                              # 1.5 s unchanged
    now[0] += 1.0
    assert [p.name for p in w.poll()] == ["r1.txt"]    # 2.5 s unchanged: complete
    assert not w.changed_since_reported(f)
    with f.open("a") as fh:
        fh.write("more\n")
    os.utime(f, ns=(1, 3 * 10**9))
    assert w.changed_since_reported(f)


def test_yes_no():
    assert parse_yes_no("Y") and not parse_yes_no("no")
    with pytest.raises(InputError):
        parse_yes_no("perhaps")


def test_tilt_units_never_assumed_and_range_checked():
    from fieldcal.campaign.manifest import Level
    from fieldcal.procedure.kinds.level import COMPENSATOR_RANGE_RAD, tilt_rad

    # mm/m is a slope: angle = atan(slope); 0.5 mm/m = atan(5e-4) rad
    up, src = parse_level("0.5 -0.25 mm/m")
    assert src == "tilts x 0.5 y -0.25 mm/m"
    assert math.isclose(tilt_rad(0.5, "mm/m"), math.atan(5e-4), rel_tol=1e-15)
    # 831 arcsec = 4.03 mrad: beyond the range, refused; 600 arcsec = 2.9 mrad is accepted
    with pytest.raises(ValueError, match="compensator range"):
        tilt_rad(831, "arcsec")
    assert tilt_rad(600, "arcsec") < COMPENSATOR_RANGE_RAD
    with pytest.raises(ValueError, match="no unit"):
        Level(tilt_x=0.01, tilt_y=0.0)
    assert Level(tilt_x=0.01, tilt_y=0.0, unit="mm/m").unit == "mm/m"


def test_tilt_signs_match_the_documented_diagram():
    # +tilt_y: the station's z tips to +X, so gravity-up seen in the station frame leans to -X;
    # +tilt_x: z tips to -Y, so up leans to +Y (README and docs/operator.md, Tilt signs)
    up_tx = parse_level("1 0 mrad")[0]  # tilt_x = 1 mrad
    up_ty = parse_level("0 1 mrad")[0]  # tilt_y = 1 mrad
    assert math.isclose(up_tx[0], 0.0, abs_tol=1e-15) and math.isclose(up_tx[1], math.sin(1e-3), rel_tol=1e-12)
    assert math.isclose(up_ty[0], -math.sin(1e-3), rel_tol=1e-12) and math.isclose(up_ty[1], 0.0, abs_tol=1e-15)
