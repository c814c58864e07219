"""What the guided session shows: step panels, the round table, import summaries, results.

Two renderings from one code path: rich (panels, coloured cells) on a terminal, and plain
(``--plain``, NO_COLOR or no tty): line by line, no colour, no cursor movement, for logs and
screen readers. Nothing relies on colour alone: a value over its tolerance carries ``!``.
Everything fits 80 columns.
"""

from __future__ import annotations

import shutil
import sys
import textwrap

from rich import box
from rich.console import Console
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from fieldcal.core.tolerance import judge_limit
from fieldcal.procedure import kinds
from fieldcal.procedure.load import resolve_value

PENDING = "-"
STYLE = {"pass": "green", "warn": "yellow", "fail": "bold red", "error": "bold red", "pending": "dim",
         "error-msg": "red", "dim": "dim", "ok": "green", "note": "cyan"}


def judge(value: float, tol: float | None) -> str:
    """pass/warn/fail of a deviation against a round tolerance, mm ("" without a tolerance)."""
    return "" if tol is None else judge_limit(value, tol)


class Screen:
    def __init__(self, plain: bool, file=None, wrap: bool = False) -> None:
        self.plain = plain
        self.wrap = wrap  # plain on a terminal (NO_COLOR): wrap at word boundaries, not mid-word

        stream = file if file is not None else sys.stdout
        try:
            self.full = not stream.isatty()  # piped or logged: full width, nothing cut (docs/operator.md)
        except (AttributeError, ValueError):
            self.full = True

        class _Console(Console):
            def on_broken_pipe(self) -> None:  # rich would exit 1: a closed pipe is no failed check
                raise BrokenPipeError()

        self.console = _Console(file=file, highlight=False, emoji=False, soft_wrap=False,
                                no_color=plain, force_terminal=False if plain else None,
                                color_system=None if plain else "auto",
                                width=4000 if (self.full and plain and file is None) else None)

    # -- basics --------------------------------------------------------------------------
    def say(self, text: str, style: str = "") -> None:
        if style == "error":
            text, style = f"error: {text}", "error-msg"
        if self.plain:  # whole lines, unwrapped: for logs, grep and screen readers
            self._plain(text)
        else:

            self.console.print(Text(text, style=STYLE.get(style, style)))

    def _plain(self, text: str) -> None:
        if self.wrap and len(text) > self._width():
            text = "\n".join(textwrap.fill(ln, self._width(), break_long_words=False, break_on_hyphens=False)
                             for ln in text.split("\n"))
        self.console.print(text, markup=False, highlight=False, soft_wrap=True)

    def _width(self) -> int:
        return max(20, shutil.get_terminal_size((80, 24)).columns)

    def cell(self, text: str, outcome: str = ""):
        if self.plain or not outcome:
            return text

        return Text(text, style=STYLE.get(outcome, ""))

    def table(self, columns: list[str], rows: list[list], title: str = "", right=()) -> None:
        if title:
            self.say(title, "bold")
        t = Table(box=None if self.plain else box.SIMPLE_HEAD, pad_edge=False, show_edge=False, expand=False)
        for c in columns:
            t.add_column(c, justify="right" if c in right else "left", no_wrap=True)
        for r in rows:
            t.add_row(*r)
        self.console.print(t)

    def panel(self, title: str, lines: list[str], outcome: str = "", short: str = "") -> None:
        """A titled block; in rich mode a title too long for the border goes into the body
        (under ``short``) instead of being cut."""
        if self.plain:
            self._plain(f"== {title} ==")
            for ln in lines:
                self._plain(ln)
            return

        width = min(80, self.console.width)
        if len(title) > width - 6:
            lines = [title, *lines]
            title = short or title.split(":")[0]
        body = Text("\n".join(lines))
        self.console.print(Panel(body, title=Text(title, style="bold"), title_align="left",
                                 border_style=STYLE.get(outcome, "blue"), width=width))

    # -- step panels ---------------------------------------------------------------------
    def step_panel(self, pos: str, ctx, step, extra: list[str] = ()) -> None:
        spec = ctx.station_spec(step["station"]) if "station" in step else None
        lines = []
        text = step.get("instruction") or (spec.instruction if spec and step["kind"] == "station" else "")
        if text:
            lines.append(" ".join(str(text).split()))
        if spec is not None:
            sees = spec.sees if isinstance(spec.sees, list) else [spec.sees]

            sees = resolve_value(list(sees), ctx.params, "", "sees")
            lines.append(f"Station {step['station']}: {spec.title}")
            lines.append(f"Must see: {', '.join(map(str, sees))}   Level: {spec.level}")
        lines.extend(extra)
        self.panel(f"{pos} {ctx.procedure}: {step['title']}", lines, short=f"{pos} {step['id']}")

    def rounds_table(self, state, tol: float | None) -> None:
        cols = state.columns()
        dev = state.deviations()
        rows = []
        for p in state.points + state.unknown():
            row = [p if p in state.points else f"{p} ?"]
            for k in cols:
                have = state.rounds.get(k, {})
                if p not in have:
                    row.append(self.cell(PENDING, "pending"))
                elif (p, k) in dev:
                    o = judge(dev[(p, k)], tol)
                    row.append(self.cell(f"{dev[(p, k)]:.3f}" + ("!" if o == "fail" else ""), o))
                else:
                    row.append(self.cell("ok", "ok"))
            rows.append(row)
        tol_txt = f", ! over {tol:g} mm" if tol is not None else ""
        self.say(f"|deviation from the mean| by round, mm ({PENDING} pending{tol_txt})", "dim")
        self.table(["point"] + [f"R{k}" for k in cols], rows, right=[f"R{k}" for k in cols])

    # -- results -------------------------------------------------------------------------
    def result(self, pos: str, step, sr, values: dict) -> None:
        kind = kinds.kind(step["kind"])
        if sr.reused:
            dev = values.get("deviation") or {}
            accepted = (f", deviation carried from {dev['carried_from']}" if dev.get("carried_from")
                        else ", deviation accepted" if dev else "")
            self.say(f"{pos} {sr.procedure}: {sr.id}: {sr.outcome}{accepted} (done earlier)", "dim")
            if sr.outcome != "fail" or "deviation" in values:
                return
            # a failure waiting for a decision: show its data again
        if kind.panel == "fits":
            self._fits(values)
        elif kind.panel == "consistency":
            self._consistency(values)
        elif kind.panel == "points":
            tol = values.get("round_tol")
            rows = []
            for p, xyz in values.get("points", {}).items():
                row = [p] + [f"{v:.3f}" for v in xyz]
                if "max_dev" in values:
                    d = max(values["max_dev"][p])
                    o = judge(d, tol)
                    row.append(self.cell(f"{d:.4f}" + ("!" if o == "fail" else ""), o))
                rows.append(row)
            cols = ["point", "x", "y", "z"] + (["max dev"] if "max_dev" in values else [])
            self.table(cols, rows, title=kind.panel_title(values), right=cols[1:])
        self.say(f"{sr.outcome.upper()}: {sr.id}: {sr.message}", sr.outcome)

    def _fits(self, values: dict) -> None:
        fits = values.get("fits") or []
        if not fits:
            return
        worst = max(fits, key=lambda f: f["rms"])
        excluded = set(values.get("excluded", []))
        rows = []
        for p, (dx, dy, dz) in worst["residuals"].items():
            d = (dx * dx + dy * dy + dz * dz) ** 0.5
            rows.append([p, f"{dx:+.4f}", f"{dy:+.4f}", f"{dz:+.4f}", f"{d:.4f}", "excluded" if p in excluded else ""])
        self.table(["point", "dx", "dy", "dz", "|e|", ""], rows, right=["dx", "dy", "dz", "|e|"],
                   title=f"fit residuals (mm), round {worst['round']} of {len(fits)} (largest RMS)")
        self.say("  ".join(f"R{f['round']}: RMS {f['rms']:.4f} max {f['max']:.4f}" for f in fits))
        self.say(f"rule: {worst['rule']}", "dim")

    def _consistency(self, values: dict) -> None:
        rows, legend = [], []
        for i, (m, res) in enumerate(values.get("methods", {}).items()):
            label = f"M{i + 1}"
            legend.append(f"{label} {m}")
            for p, v in res["points"].items():
                rows.append([label, p, *[f"{d:+.3f}" for d in v["mean_diff"]], f"{max(v['max_diff']):.3f}",
                             self.cell(v["outcome"], v["outcome"])])
        self.table(["method", "point", "dx", "dy", "dz", "max all", "outcome"], rows,
                   right=["dx", "dy", "dz", "max all"], title="inside - outside (mm): mean difference, largest of all")
        if legend:
            self.say("methods: " + ", ".join(legend), "dim")
        if values.get("rule"):
            self.say(f"rule: {values['rule']}", "dim")

    def failure(self, step, sr, why: str, options: list[str], evidence=()) -> None:
        lines = [sr.message, "", f"Why it matters: {why}"] + list(evidence)
        self.panel(f"FAILED: {sr.procedure}: {step['title']}",
                   lines + ["", "Options: " + ", ".join(options)], "fail", short=f"FAILED: {step['id']}")

    def summary(self, report, deviations: list[str], exclusions: list[str]) -> None:
        counts: dict[str, int] = {}
        for s in report.steps:
            o = s.outcome
            if o == "fail" and "deviation" in report.details.get(s.procedure, {}).get(s.id, {}):
                o = "fail (accepted)"
            counts[o] = counts.get(o, 0) + 1
        lines = [f"{len(report.steps)} steps: " + ", ".join(f"{n} {o}" for o, n in sorted(counts.items())),
                 "Fields: " + (", ".join(f"{n} ({len(p)} points)" for n, p in report.fields.items()) or "none")]
        cons = report.consistency
        if cons:
            mean = max(max(v["abs_mean_diff"]) for m in cons.values() for v in m.values())
            allv = max(max(v["max_diff"]) for m in cons.values() for v in m.values())
            lines.append(f"Consistency: means within {mean:.3f} mm, all measurements within {allv:.3f} mm")
        lines += [f"Deviation accepted: {d}" for d in deviations]
        lines += [f"Excluded: {e}" for e in exclusions]
        lines.append(f"Overall: {report.verdict.text}")
        self.panel(f"Campaign {report.campaign}: summary", lines, report.outcome, short="Summary")

    def status(self, rows: list[tuple[str, str, str, str]]) -> None:
        """rows: (procedure, step, outcome, message); one line per procedure (fits 80x24)."""
        by_proc: dict[str, list] = {}
        for p, st, o, m in rows:
            by_proc.setdefault(p, []).append((st, o, m))
        out = []
        for p, steps in by_proc.items():
            done = [s for s in steps if s[1] != "pending"]
            bad = [f"{s[0]} {s[1]}" for s in steps if s[1] in ("fail", "error", "accepted")]
            failed = any(s[1] in ("fail", "error") for s in steps)
            nxt = next((s[0] for s in steps if s[1] == "pending"), None)
            state = "done" if nxt is None else f"next {nxt}"
            o = "fail" if failed else "pass" if nxt is None else "pending"
            out.append([p if self.full else p[:28], f"{len(done)}/{len(steps)}", self.cell(state, o),
                        ", ".join(bad)])
        self.table(["procedure", "steps", "state", "failed"], out, title="Campaign status")
