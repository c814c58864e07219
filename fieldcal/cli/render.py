"""Renderings of run results: steps, fields and the consistency table.

In a terminal they are rich tables; piped or logged, the same tables are written as plain text
with rich's characters (fieldcal/cli/boxtable.py, docs/startup-and-import.md)."""

from __future__ import annotations

import re
import sys

from fieldcal.cli import boxtable

STEP_HEADS = ("step", "outcome", "message")


def render_run(report, out=None) -> None:
    """The run's steps, fields, consistency and verdict; on stdout when ``out`` is None."""
    steps = []  # rows (step, outcome, message), None between procedures
    heads = set()  # the rows that name a procedure (bold in a terminal)
    current = None
    for s in report.steps:
        if s.procedure != current:
            if current is not None:
                steps.append(None)
            heads.add(len(steps))
            steps.append((s.procedure, "", ""))
            current = s.procedure
        steps.append(("  " + s.id + (" (done)" if s.reused else ""), s.outcome, s.message))
    title = f"Campaign {report.campaign}: steps"
    overall = f"overall: {report.verdict.text}" + _risk_words(report)
    if out is None and boxtable.plain_stdout() and _plain_run(report, title, steps, overall):
        return
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table

    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import console, outcome_style

    out = out or console()
    t = Table(title=title, show_lines=False)
    tty = out.is_terminal  # piped or logged: full width, nothing folded (docs/operator.md)
    t.add_column("step", overflow="fold", max_width=22 if tty else None)
    t.add_column("outcome")
    t.add_column("message", overflow="fold", ratio=1 if tty else None)
    for i, row in enumerate(steps):
        if row is None:
            t.add_section()
        elif i in heads:
            t.add_row(f"[bold]{row[0]}[/bold]", "", "")
        else:
            st = outcome_style(row[1])
            t.add_row(row[0], f"[{st}]{row[1]}[/{st}]", row[2])
    out.print(t)
    render_fields(report.fields, out)
    if report.consistency:
        render_consistency(report.consistency, out)
    st = outcome_style(report.outcome) or "bold"
    out.print(f"overall: [{st}]{report.verdict.text}[/{st}]" + _risk_words(report))


def _plain_run(report, title: str, steps: list, overall: str) -> bool:
    """render_run as rich prints it on a pipe, written as plain text; False (nothing written)
    when some text is not plain for rich (boxtable.plain_ok)."""
    parts = []
    texts = [title, overall] + [c for r in steps if r is not None for c in r]
    if report.fields and any(report.fields.values()):
        heads, rows, right = _field_rows(report.fields)
        texts += [c for r in rows if r is not None for c in r]
        parts.append((FIELDS_TITLE, heads, rows, right))
    if report.consistency:
        heads, rows, right = _consistency_rows(report.consistency)
        texts += [c for r in rows if r is not None for c in r]
        parts.append((CONSISTENCY_TITLE, heads, rows, right))
    if report.consistency:
        texts.append(_legend(report.consistency))
    if not boxtable.plain_ok(texts):
        return False
    text = [boxtable.table(title, STEP_HEADS, steps)]
    for p in parts:
        text.append(_plain_text(*p) if sum(r is not None for r in p[2]) > PLAIN_ROWS else boxtable.table(*p))
    if any(t is None for t in text):
        return False
    if report.consistency:
        text.append(_legend(report.consistency) + "\n")
    text.append(overall + "\n")
    sys.stdout.write("".join(text))
    sys.stdout.flush()
    return True


def _risk_words(report) -> str:
    """The campaign's overall false-fail risk beside the verdict (docs/uncertainty.md)."""
    risk = getattr(report, "risk", None) or {}
    if not risk.get("tolerances"):
        return ""
    worst = max(risk["tolerances"].items(), key=lambda kv: kv[1]["false_fail"])
    s = (f" (decision rule {risk['decision_rule']}; an honest campaign with this instrument and geometry fails "
         f"{100 * risk['campaign_false_fail']:.1f} % of the time; "
         f"largest: {worst[0]} {100 * worst[1]['false_fail']:.1f} %")
    if risk.get("not_stated"):
        s += f"; {len(risk['not_stated'])} tolerance(s) without a stated risk"
    return s + ")"


FIELDS_TITLE = "Published fields (mm; assembly frame, or a multilateration datum)"
CONSISTENCY_TITLE = "Consistency, inside - outside (mm)"


def _field_rows(fields: dict):
    """Heads, rows (None between fields) and right-justified columns of the fields table."""
    rows = []
    for f, pts in fields.items():
        for k, n in enumerate(sorted(pts, key=_natural)):
            rows.append((f if k == 0 else "", n, *[f"{v:.3f}" for v in pts[n]]))
        rows.append(None)
    return ("field", "point", "x", "y", "z"), rows, {2, 3, 4}


def render_fields(fields: dict, out) -> None:
    if not any(fields.values()):
        return
    heads, rows, right = _field_rows(fields)
    if sum(r is not None for r in rows) > PLAIN_ROWS:
        return _plain(out, FIELDS_TITLE, heads, [r for r in rows if r is not None], right=right)
    out.print(_rich_table(FIELDS_TITLE, heads, rows, right))


METHOD_LABELS = {"multipoint": "M1", "two-point-level": "M2", "two-station": "M3"}
CONSISTENCY_HEADS = ("m", "point", "mean dx", "dy", "dz", "max dx", "dy", "dz", "ok")


def _consistency_rows(consistency: dict):
    """Heads, rows (None between methods) and right-justified columns of the consistency table."""
    rows = []
    for m, pts in consistency.items():
        for p, v in pts.items():
            rows.append((METHOD_LABELS.get(m, m), p, *[f"{d:+.3f}" for d in v["mean_diff"]],
                         *[f"{d:.3f}" for d in v["max_diff"]], v["outcome"]))
        rows.append(None)
    return CONSISTENCY_HEADS, rows, set(range(2, 8))


def render_consistency(consistency: dict, out) -> None:
    heads, rows, right = _consistency_rows(consistency)
    if sum(r is not None for r in rows) > PLAIN_ROWS:
        _plain(out, CONSISTENCY_TITLE, heads, [r for r in rows if r is not None], right=right)
        return _consistency_legend(consistency, out)
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import outcome_style

    styled = [r if r is None else (*r[:-1], f"[{outcome_style(r[-1])}]{r[-1]}[/{outcome_style(r[-1])}]")
              for r in rows]
    out.print(_rich_table(CONSISTENCY_TITLE, heads, styled, right))
    _consistency_legend(consistency, out)


def _rich_table(title: str, heads, rows, right):
    """A rich Table of ``rows`` (None: a section line), the columns in ``right`` right-justified."""
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table

    t = Table(title=title)
    for i, c in enumerate(heads):
        t.add_column(c, justify="right" if i in right else "left")
    for r in rows:
        if r is None:
            t.add_section()
        else:
            t.add_row(*r)
    return t


def _legend(consistency: dict) -> str:
    legend = ", ".join(f"{METHOD_LABELS.get(m, m)} {m}" for m in consistency)
    return (f"methods: {legend}. mean = signed difference of the means; max = largest difference among "
            "all individual measurements inside and outside.")


def _consistency_legend(consistency: dict, out) -> None:
    out.print(_legend(consistency))


# Above this many rows a table is written as plain fixed-width text: rich lays out every cell
# (about 2 ms a row), which made the table the largest cost of a 21,000-observation run.
PLAIN_ROWS = 200


def _plain(out, title: str, heads, rows, right=frozenset()) -> None:
    """A big table as plain aligned text, every row kept (the same columns as the rich one)."""
    out.file.write(_plain_text(title, heads, rows, right))
    out.file.flush()


def _plain_text(title: str, heads, rows, right=frozenset()) -> str:
    rows = [r for r in rows if r is not None]
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(heads)]

    def line(cells):
        return "  ".join(c.rjust(w) if i in right else c.ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return "\n".join([title, line(heads), "  ".join("-" * w for w in widths)] + [line(r) for r in rows]) + "\n"


def _natural(s: str):
    return [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", s)]
