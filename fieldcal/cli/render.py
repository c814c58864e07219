"""Rich renderings of run results: steps, fields and the consistency table."""

from __future__ import annotations

import re


def render_run(report, out=None) -> None:
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table

    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import console, outcome_style

    out = out or console()
    t = Table(title=f"Campaign {report.campaign}: steps", show_lines=False)
    tty = out.is_terminal  # piped or logged: full width, nothing folded (docs/operator.md)
    t.add_column("step", overflow="fold", max_width=22 if tty else None)
    t.add_column("outcome")
    t.add_column("message", overflow="fold", ratio=1 if tty else None)
    current = None
    for s in report.steps:
        if s.procedure != current:
            if current is not None:
                t.add_section()
            t.add_row(f"[bold]{s.procedure}[/bold]", "", "")
            current = s.procedure
        st = outcome_style(s.outcome)
        t.add_row("  " + s.id + (" (done)" if s.reused else ""), f"[{st}]{s.outcome}[/{st}]", s.message)
    out.print(t)
    render_fields(report.fields, out)
    if report.consistency:
        render_consistency(report.consistency, out)
    st = outcome_style(report.outcome) or "bold"
    out.print(f"overall: [{st}]{report.verdict.text}[/{st}]" + _risk_words(report))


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


def render_fields(fields: dict, out) -> None:
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table

    if not any(fields.values()):
        return
    title = "Published fields (mm; assembly frame, or a multilateration datum)"
    if sum(len(p) for p in fields.values()) > PLAIN_ROWS:
        rows = [(f if k == 0 else "", n, *[f"{v:.3f}" for v in pts[n]])
                for f, pts in fields.items() for k, n in enumerate(sorted(pts, key=_natural))]
        return _plain(out, title, ("field", "point", "x", "y", "z"), rows, right={2, 3, 4})
    t = Table(title=title)
    t.add_column("field")
    t.add_column("point")
    for c in ("x", "y", "z"):
        t.add_column(c, justify="right")
    for f, pts in fields.items():
        for k, n in enumerate(sorted(pts, key=_natural)):
            t.add_row(f if k == 0 else "", n, *[f"{v:.3f}" for v in pts[n]])
        t.add_section()
    out.print(t)


METHOD_LABELS = {"multipoint": "M1", "two-point-level": "M2", "two-station": "M3"}


def render_consistency(consistency: dict, out) -> None:
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table

    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import outcome_style

    title = "Consistency, inside - outside (mm)"
    heads = ("m", "point", "mean dx", "dy", "dz", "max dx", "dy", "dz", "ok")
    if sum(len(p) for p in consistency.values()) > PLAIN_ROWS:
        rows = [(METHOD_LABELS.get(m, m), p, *[f"{d:+.3f}" for d in v["mean_diff"]],
                 *[f"{d:.3f}" for d in v["max_diff"]], v["outcome"])
                for m, pts in consistency.items() for p, v in pts.items()]
        _plain(out, title, heads, rows, right=set(range(2, 8)))
        return _consistency_legend(consistency, out)
    t = Table(title=title)
    for c in heads:
        t.add_column(c, justify="left" if c in ("m", "point", "ok") else "right")
    for m, pts in consistency.items():
        for p, v in pts.items():
            st = outcome_style(v["outcome"])
            t.add_row(METHOD_LABELS.get(m, m), p, *[f"{d:+.3f}" for d in v["mean_diff"]],
                      *[f"{d:.3f}" for d in v["max_diff"]], f"[{st}]{v['outcome']}[/{st}]")
        t.add_section()
    out.print(t)
    _consistency_legend(consistency, out)


def _consistency_legend(consistency: dict, out) -> None:
    legend = ", ".join(f"{METHOD_LABELS.get(m, m)} {m}" for m in consistency)
    out.print(f"methods: {legend}. mean = signed difference of the means; max = largest difference among "
              "all individual measurements inside and outside.")


# Above this many rows a table is written as plain fixed-width text: rich lays out every cell
# (about 2 ms a row), which made the table the largest cost of a 21,000-observation run.
PLAIN_ROWS = 200


def _plain(out, title: str, heads, rows, right=frozenset()) -> None:
    """A big table as plain aligned text, every row kept (the same columns as the rich one)."""
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(heads)]

    def line(cells):
        return "  ".join(c.rjust(w) if i in right else c.ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    text = "\n".join([title, line(heads), "  ".join("-" * w for w in widths)] + [line(r) for r in rows])
    out.file.write(text + "\n")
    out.file.flush()


def _natural(s: str):
    return [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", s)]
