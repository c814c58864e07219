"""Piped output of `fieldcal run` written without rich is what rich prints (fieldcal/cli/boxtable.py)."""

from __future__ import annotations

import io
import sys
from types import SimpleNamespace

from hypothesis import given, settings
from hypothesis import strategies as st
from rich.cells import cell_len
from rich.console import Console
from rich.table import Table

from fieldcal.cli import _output, boxtable, render

# ASCII with what rich reads as syntax ([tag], :emoji:, \ escapes), wide, combining and control
# characters, and narrow non-ASCII ones (units and symbols a message may hold)
NARROW = "aZ09 -_.,|=+()[]/\\#@*" + "µ°±éΩ≤→—"
texts = st.one_of(st.text(alphabet=NARROW, max_size=12), st.text(alphabet=NARROW + ":中😀\u0301\t\u200b", max_size=12))


def pipe_console(buf) -> Console:
    """The console fieldcal/cli/_output.console() makes for a pipe."""
    return Console(file=buf, no_color=False, highlight=False, soft_wrap=True, width=_output.PIPE_WIDTH,
                   force_terminal=False)


def rich_text(title, heads, rows, right) -> str:
    buf = io.StringIO()
    t = Table(title=title)
    for i, h in enumerate(heads):
        t.add_column(h, justify="right" if i in right else "left")
    for r in rows:
        if r is None:
            t.add_section()
        else:
            t.add_row(*r)
    pipe_console(buf).print(t)
    return buf.getvalue()


@st.composite
def tables(draw):
    n = draw(st.integers(1, 4))
    heads = draw(st.lists(texts.filter(bool), min_size=n, max_size=n))
    rows = draw(st.lists(st.one_of(st.none(), st.lists(texts, min_size=n, max_size=n).map(tuple)),
                         min_size=1, max_size=6).filter(lambda rs: any(r is not None for r in rs)))
    right = draw(st.sets(st.integers(0, n - 1)))
    title = draw(st.one_of(st.none(), texts.filter(bool)))
    return title, heads, rows, right


@settings(max_examples=400, deadline=None)
@given(tables())
def test_a_plain_table_is_what_rich_prints_on_a_pipe(t):
    title, heads, rows, right = t
    every = list(heads) + [c for r in rows if r is not None for c in r] + ([title] if title else [])
    if not boxtable.plain_ok(every):
        return
    assert boxtable.table(title, heads, rows, right) == rich_text(title, heads, rows, right)


def test_rich_syntax_and_wide_or_control_characters_are_not_plain():
    for bad in ("[bold]x", "a [/] b", "[#fff]", "[@click]", ":smile:", "12:30:00", "中", "😀", "e\u0301",
                "a\tb", "a\nb", "\u200b", "\x1b[1m", "\\[x"):
        assert not boxtable.plain_ok([bad]), bad
    for ok in ("M = [3000.0, 0.0, 5000.0]", "RMS: 0.015 mm", "±0.02 mm at 20 °C", "[ERS1, ERS2]", "a\\b"):
        assert boxtable.plain_ok([ok]), ok


def test_every_character_taken_as_narrow_is_one_cell_for_rich():
    narrow = [chr(o) for o in range(0x20, 0x3000) if boxtable._narrow(chr(o))]
    assert len(narrow) > 1000
    assert [c for c in narrow if cell_len(c) != 1] == []


def _report(message: str = "6 points x 3 rounds", campaign: str = "HULL-3"):
    steps = [SimpleNamespace(procedure="external-field", id="setup-out", reused=False, outcome="pass",
                             message="station OUT set up"),
             SimpleNamespace(procedure="external-field", id="measure-out", reused=True, outcome="warn",
                             message=message),
             SimpleNamespace(procedure="inner-field-multipoint", id="locate-in", reused=False, outcome="fail",
                             message="RMS 0.2 mm > 0.05 mm")]
    fields = {"external": {"ERS10": [1.0, -2.0, 3.0], "ERS2": [4000.25, 5.0, -6.0]}, "empty": {},
              "inner/multipoint": {"ERS5": [484.849, -942.583, 4477.689]}}
    consistency = {"multipoint": {"P1": {"mean_diff": [-0.023, 0.0, 0.019], "max_diff": [0.031, 0.039, 0.038],
                                         "outcome": "pass"}},
                   "two-station": {"P1": {"mean_diff": [0.01, -0.02, 0.0], "max_diff": [0.03, 0.02, 0.01],
                                          "outcome": "fail"}}}
    risk = {"decision_rule": "simple", "campaign_false_fail": 0.04,
            "tolerances": {"external-field:average-out": {"false_fail": 0.01}}}
    return SimpleNamespace(campaign=campaign, steps=steps, fields=fields, consistency=consistency, outcome="fail",
                           verdict=SimpleNamespace(text="FAIL"), risk=risk)


def _stdout(monkeypatch):
    buf = io.BytesIO()
    out = io.TextIOWrapper(buf, encoding="utf-8")
    monkeypatch.setattr(sys, "stdout", out)
    monkeypatch.delenv("FORCE_COLOR", raising=False)
    monkeypatch.delenv("TTY_COMPATIBLE", raising=False)
    return lambda: (out.flush(), buf.getvalue().decode())[1]


def test_a_piped_run_prints_without_rich_what_rich_prints(monkeypatch):
    for report in (_report(), _report(message="x" * 300, campaign="C [bold]")):
        got = _stdout(monkeypatch)
        render.render_run(report)  # plain when its text is plain, rich otherwise
        plain = got()
        got = _stdout(monkeypatch)
        render.render_run(report, _output.console())  # always rich
        assert plain == got()
        assert "overall: FAIL (decision rule simple" in plain and "M3 two-station" in plain


def test_the_plain_path_writes_the_run_without_rich(monkeypatch):
    got = _stdout(monkeypatch)
    assert render._plain_run(_report(), "Campaign HULL-3: steps",
                             [("external-field", "", ""), ("  setup-out", "pass", "ok")], "overall: FAIL")
    lines = got().splitlines()
    assert lines[0] == "Campaign HULL-3: steps" and lines[1].startswith("┏━") and lines[-1] == "overall: FAIL"
    got = _stdout(monkeypatch)
    assert not render._plain_run(_report(), "Campaign :x: steps", [], "overall: FAIL")
    assert got() == ""
