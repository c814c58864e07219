"""Rich renderings of run results: steps, fields and the consistency table."""

from __future__ import annotations


def render_run(report, out=None) -> None:
    from rich.table import Table

    from fieldcal.cli._output import console, outcome_style

    out = out or console()
    t = Table(title=f"Campaign {report.campaign}: steps", show_lines=False)
    t.add_column("step", overflow="fold", max_width=22)
    t.add_column("outcome")
    t.add_column("message", overflow="fold", ratio=1)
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
    st = outcome_style(report.outcome)
    out.print(f"overall: [{st}]{report.outcome.upper()}[/{st}]")


def render_fields(fields: dict, out) -> None:
    from rich.table import Table

    names = sorted({p for pts in fields.values() for p in pts}, key=_natural)
    if not names:
        return
    t = Table(title="Published fields (mm; assembly frame, or the datum of a multilateration field)")
    t.add_column("point")
    for f in fields:
        t.add_column(f, justify="right")
    for n in names:
        t.add_row(n, *[("  ".join(f"{v:.3f}" for v in fields[f][n]) if n in fields[f] else "") for f in fields])
    out.print(t)


def render_consistency(consistency: dict, out) -> None:
    from rich.table import Table

    from fieldcal.cli._output import outcome_style

    t = Table(title="Consistency, inside - outside (mm): signed mean difference | largest of all measurements")
    for c in ("method", "point", "dx", "dy", "dz", "max dx", "max dy", "max dz", "outcome"):
        t.add_column(c, justify="left" if c in ("method", "point", "outcome") else "right")
    for m, pts in consistency.items():
        for p, v in pts.items():
            st = outcome_style(v["outcome"])
            t.add_row(m, p, *[f"{d:+.3f}" for d in v["mean_diff"]], *[f"{d:.3f}" for d in v["max_diff"]],
                      f"[{st}]{v['outcome']}[/{st}]")
    out.print(t)


def _natural(s: str):
    import re

    return [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", s)]
