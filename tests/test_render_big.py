"""A big published field prints as plain aligned text with every row (fieldcal/cli/render.py)."""

from __future__ import annotations

import io

from rich.console import Console

from fieldcal.cli import render


def _console(buf):
    return Console(file=buf, width=100, force_terminal=False, color_system=None)


def test_a_small_field_keeps_the_rich_table_and_a_big_one_every_row_as_plain_text():
    small = {"external": {"ERS1": [1.0, 2.0, 3.0], "ERS2": [4.0, 5.0, 6.0]}}
    buf = io.StringIO()
    render.render_fields(small, _console(buf))
    assert "┃" in buf.getvalue() or "│" in buf.getvalue()

    n = render.PLAIN_ROWS + 1
    big = {"external": {f"P{i}": [1000.0 + i, -2.5 * i - 1.0, 3000.125] for i in range(n)}}
    buf = io.StringIO()
    render.render_fields(big, _console(buf))
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("Published fields (mm")
    assert lines[1].split() == ["field", "point", "x", "y", "z"]
    rows = lines[3:]
    assert len(rows) == n
    assert rows[0].split() == ["external", "P0", "1000.000", "-1.000", "3000.125"]
    assert rows[-1].split() == [f"P{n - 1}", f"{1000.0 + n - 1:.3f}", f"{-2.5 * (n - 1) - 1.0:.3f}", "3000.125"]
    assert len({len(r) for r in rows}) == 1  # right-aligned numbers: every row the same width


def test_a_big_consistency_table_is_plain_with_its_legend():
    n = render.PLAIN_ROWS + 1
    pts = {f"P{i}": {"mean_diff": [0.01, -0.02, 0.0], "max_diff": [0.03, 0.02, 0.01], "outcome": "pass"}
           for i in range(n)}
    buf = io.StringIO()
    render.render_consistency({"multipoint": pts}, _console(buf))
    text = buf.getvalue()
    assert text.count(" pass") == n and "M1 multipoint" in text and "+0.010" in text
