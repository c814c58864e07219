"""The result sheets: Summary (verdict first), the field sheets (tables 1-4 of the seed
paper), Consistency (tables 5-7) and Self-calibration. One function per sheet; the shared
row helpers are in workbook.Sheet and the print set-up in layout (docs/report.md)."""

from __future__ import annotations

from fieldcal.core.tolerance import WARN_FRACTION, judge_limit
from fieldcal.errors import InputError
from fieldcal.procedure import kinds
from fieldcal.procedure.kinds._base import as_float, g
from fieldcal.procedure.verdict import RULE as VERDICT_RULE  # the one verdict rule
from fieldcal.procedure.verdict import accepted, deviation_of
from fieldcal.report import stated
from fieldcal.report.chart import add_charts
from fieldcal.report.layout import VERDICT_FILLS, Style
from fieldcal.report.workbook import INT, MM, MM_COORD, Sheet

AXES = ("x", "y", "z")
NOT_JUDGED = "recorded, not judged"


def rule_of(step) -> tuple[str, float | None, float | None, str]:
    """(what is compared, tolerance 1 mm, tolerance 2 mm, the decision rule) of a step: the
    step kind's own rule (fieldcal/procedure/kinds), else the rule recorded with its result."""

    kind = kinds.get(step.kind)
    ruled = kind.rule(step.spec, step.result) if kind is not None else None
    if ruled is not None:
        return ruled
    if "rule" in step.result:
        return step.kind, None, None, str(step.result["rule"])
    return "", None, None, NOT_JUDGED


SUMMARY_WIDTHS = (24, 12, 20, 16, 18, 17, 15, 15)   # landscape: 137 units
SUMMARY_SPLIT = 5                                    # the right-hand label/value pairs start at E
DECISION_SPANS = ((1, 1), (2, 2), (3, 4), (5, 5), (6, 6), (7, 8))
DECISION_HEAD = ("Procedure / step", "Point", "What", "Who", "When (UTC)", "Reason")


def counts(data) -> dict[str, int]:
    """Steps per outcome (a failed step whose deviation was accepted counted as accepted,
    one carrying an accepted deviation as carried), exclusions and superseded imports."""
    out = {"pass": 0, "warn": 0, "fail": 0, "error": 0, "pending": 0, "accepted": 0,
           "carried": 0}
    for s in data.steps:
        if accepted(s.outcome, s.result):
            out["carried" if deviation_of(s.result).get("carried_from") else "accepted"] += 1
        else:
            out[s.outcome if s.outcome in out else "error"] += 1
    kinds = [d.kind for d in data.decisions]
    out["exclusions"] = kinds.count("exclusion")
    out["superseded"] = kinds.count("superseded")
    return out


def verdict_text(data) -> str:
    """'FAIL', 'PASS with 1 accepted deviation' ... (the one rule of fieldcal.procedure.verdict)."""
    return data.verdict_text or data.verdict.upper()


def verdict_line(data) -> str:
    n = counts(data)
    parts = [f"{n['pass']} steps passed", f"{n['warn']} warned", f"{n['fail']} failed"]
    if n["error"]:
        parts.append(f"{n['error']} in error")
    parts.append(f"{n['pending']} not run")
    tail = (f"; {n['accepted']} failed result(s) accepted as deviations"
            + (f" ({n['carried']} later step(s) carrying them)" if n["carried"] else "")
            + f", {n['exclusions']} point(s) excluded from fits, {n['superseded']} import(s) "
            "superseded")
    return f"Overall verdict {verdict_text(data)}: " + ", ".join(parts) + tail


def signed_text(sigs: list[dict]) -> str:
    if not sigs:
        return ("unsigned when written (signatures added later are in REPORT.xlsx.sig.json: "
                "check them with fieldcal verify)")
    return "; ".join(f"signed '{s['meaning']}' by {s['name']} ({s['signer']}, key {s['key_id']}) "
                     f"at {s['signed_at']}" for s in sigs)


def summary(sh: Sheet, data, branding, sigs: list[dict], obs_sheets: list[str]) -> None:
    """Page 1: the verdict (large, coloured), the counts and who/what/when, the
    deviations and exclusions with their reasons, the consistency per method; then the
    procedures, the steps and the decision rules."""
    sh.widths(*SUMMARY_WIDTHS)
    sh.title(branding.title)
    if branding.company:
        sh.text(2, 1, branding.company, bold=True)
    if branding.logo is not None:
        _logo(sh, branding.logo)
    sh.row = 3
    v = data.verdict
    big = Style(bold=True, size=26, colour="FFFFFF", fill="v-" + (v if v in VERDICT_FILLS else "fail"),
                align="center", valign="center")
    sh.para_at(sh.row, 1, verdict_text(data), big, line_pt=34)
    sh.row += 1
    sh.para_at(sh.row, 1, verdict_line(data), Style(bold=True, size=12), line_pt=17)
    sh.row += 1
    sh.kv("Verdict rule", VERDICT_RULE)
    sh.skip()
    dates = [(k[:1].upper() + k[1:] + " (UTC)", val) for k, val in data.dates.items()]
    pairs = [(("Overall verdict", verdict_text(data)), ("Report id", data.report_id)),
             (("Campaign", data.campaign), ("Site", data.site)),
             (("Operator", data.operator[1]), ("Operator id", data.operator[0])),
             (("Instrument", data.instrument[0]), ("Instrument serial", data.instrument[1])),
             (("Software", f"fieldcal {data.tool_version}"), ("Supersedes", data.supersedes or "none"))]
    pairs += [(dates[i], dates[i + 1] if i + 1 < len(dates) else None)
              for i in range(0, len(dates), 2)]
    for left, right in pairs:
        sh.kv2(left, right, SUMMARY_SPLIT)
    if data.supersedes:
        sh.kv("Reason for amendment", data.reason or "")
    for k, val in branding.cover_fields:
        sh.kv(k, val)
    sh.kv("Signatures", signed_text(sigs))
    sh.kv("Audit-chain head (basis)", data.basis_head)
    if len(obs_sheets) > 1:
        sh.kv("Observations", f"{data.n_observations} observations on {len(obs_sheets)} sheets "
              f"({', '.join(obs_sheets)}): an Excel sheet holds at most 1,048,576 rows")
    sh.skip()
    decisions_table(sh, data.decisions, "Deviations and exclusions (every point left out of a "
                    "fit, every failed result accepted, every import superseded, with its reason)",
                    DECISION_SPANS)
    sh.skip()
    consistency_summary(sh, data)
    sh.skip()
    sh.caption("Procedures run (recipe name, version and SHA-256 of the recipe file)")
    spans = ((1, 1), (2, 2), (3, 5), (6, 8))
    sh.theader(["Procedure", "Version", "Title", "Recipe SHA-256"], spans)
    for p in data.procedures:
        note = ("" if p.run_sha256 in (None, p.sha256)
                else " (the recipe file changed since the run that published its field)")
        sh.tline([p.name, p.version, p.title + note, p.sha256], spans, [None, INT])
    sh.skip()
    sh.caption("Steps and their outcome (failed and warned steps shaded and named in capitals)")
    spans = ((1, 1), (2, 2), (3, 3), (4, 4), (5, 5), (6, 8))
    sh.theader(["Procedure", "Step", "Kind", "Outcome", "Run at (UTC)", "Message"], spans)
    for s in data.steps:
        text, fill = step_mark(s)
        sh.tline([s.procedure, s.id, s.kind, text, s.created_at.replace("T", " ", 1), s.message],
                 spans, outcome=fill)
    sh.skip()
    sh.caption("Decision rule of every judged step (tolerances in mm: round_tol, or rms_tol / "
               "max_tol of a best fit, or mean_tol / all_tol of the consistency check)")
    spans = ((1, 1), (2, 2), (3, 3), (4, 4), (5, 5), (6, 8))
    sh.theader(["Procedure", "Step", "Tolerance 1", "Tolerance 2", "Compared", "Decision rule"],
               spans)
    for s in data.steps:
        what, t1, t2, rule = rule_of(s)
        if rule == NOT_JUDGED:
            continue
        sh.tline([s.procedure, s.id, t1, t2, what, rule], spans, outcome=step_mark(s)[1])
    sh.skip()
    stated.summary_risk(sh, data)
    if branding.footer:
        sh.skip()
        sh.note(branding.footer)


def mark(outcome: str) -> str:
    """The outcome in words, in capitals when it needs attention (black-and-white prints)."""
    o = str(outcome or "")
    return o.upper() if o in ("fail", "warn", "error", "pending") else o


def step_mark(s) -> tuple[str, str]:
    """(outcome in words, outcome to shade by) of a step: an accepted deviation (or a step
    carrying one) is not counted as failed, so it is shaded amber and says so."""
    text = mark(s.outcome)
    if not accepted(s.outcome, s.result):
        return text, s.outcome
    carried = deviation_of(s.result).get("carried_from")
    return (f"{text} (carries the accepted deviation of {carried})" if carried
            else f"{text} (accepted deviation)"), "warn"


def decisions_table(sh: Sheet, decisions, caption: str, spans) -> None:
    """Step, point, what, who, when, reason of each decision; with three spans, compact:
    (step and point, what/who/when, reason)."""
    sh.caption(caption)
    compact = len(spans) == 3
    sh.theader(("Procedure / step / point", "What, who, when (UTC)", "Reason") if compact
               else DECISION_HEAD, spans)
    if not decisions:
        sh.tline(["none"] + [""] * (len(spans) - 1), spans)
        return
    for d in decisions:
        where = f"{d.procedure} / {d.step}" if d.step else d.procedure
        when = d.when.replace("T", " ", 1)  # ISO 8601 with a space: breaks between date and time
        values = [where, d.point, d.what, d.who, when, d.reason]
        if compact:
            values = [where + (f" / {d.point}" if d.point else ""),
                      f"{d.what}; by {d.who or '?'} at {when or '?'}", d.reason]
        sh.tline(values, spans, outcome="warn" if d.kind != "superseded" else None)


def consistency_summary(sh: Sheet, data) -> None:
    runs = [s for s in data.steps if s.kind == "consistency" and s.result.get("methods")]
    if not runs:
        return
    sh.caption("Consistency inside vs outside per inner-field method (details: tables 5-7 on "
               "the Consistency sheet; mm)", keep=3)
    spans = ((1, 1), (2, 2), (3, 3), (4, 5), (6, 6), (7, 7), (8, 8))
    sh.theader(["Method", "Outcome", "Check points",
                "Largest |mean inside - mean outside|", "mean_tol", "Largest mutual difference",
                "all_tol"], spans)
    for s in runs:
        res = s.result
        for m, mv in res["methods"].items():
            pts = mv.get("points") or {}
            mean = max((max(v["abs_mean_diff"]) for v in pts.values()), default=None)
            mut = max((max(v["max_diff"]) for v in pts.values()), default=None)
            sh.tline([m, mark(mv.get("outcome")), len(pts), mean, as_float(mv.get("mean_tol", res.get("mean_tol"))),
                      mut, as_float(mv.get("all_tol", res.get("all_tol")))], spans, [None, None, INT],
                     outcome=mv.get("outcome"))


def _logo(sh: Sheet, path) -> None:
    try:
        from openpyxl.drawing.image import Image
        img = Image(str(path))
    except ImportError:
        raise InputError("the report template names a logo, which needs Pillow",
                         context=str(path), hint="pip install pillow, or set logo: null") from None
    except Exception as exc:  # noqa: BLE001 - Pillow's many errors on a bad image
        raise InputError(f"cannot read the logo: {exc}", context=str(path)) from None
    sh.images.append((img, "H1"))


TABLE_NO = {"external": 1, "inner/multipoint": 2, "inner/two-point-level": 3, "inner/two-station": 4}
FIELD_WIDTHS = (16, 13, 13, 13, 11, 11, 11, 9)        # portrait: 97 units (scaled to fit)
FIELD_DECISION_SPANS = ((1, 1), (2, 2), (3, 4), (5, 5), (6, 6), (7, 8))


def field_sheets(data) -> list[tuple[str, str]]:
    """(field name, sheet title) in order: external, the inner methods, any others."""
    names = list(data.fields)
    ext = [n for n in names if n == "external"]
    inner = [n for n in names if n.startswith("inner/")]
    rest = [n for n in names if n not in ext and n not in inner and not n.startswith("multilateration/")]
    return ([(n, "External field") for n in ext]
            + [(n, "Inner " + n.split("/", 1)[1]) for n in inner]
            + [(n, "Field " + n) for n in rest])


def _table_name(name: str) -> str:
    no = TABLE_NO.get(name)
    what = ("external field" if name == "external" else
            f"inner field, method {name.split('/', 1)[1]}" if name.startswith("inner/") else
            f"field {name}")
    return f"Table {no}: {what}" if no else what[:1].upper() + what[1:]


def field_sheet(sh: Sheet, data, name: str) -> None:
    """Tables 1-4: the published field's nominal coordinates and the round deviations."""
    sh.widths(*FIELD_WIDTHS)
    prov = data.provenance.get(name, {})
    points = data.fields[name]
    src = data.step(prov.get("procedure", ""), prov.get("source_step", ""))
    tol = as_float(src.result.get("round_tol")) if src else None
    n = prov.get("rounds")
    sh.title(f"{_table_name(name)}: ERS nominal coordinates and round deviations")
    sh.kv("Field", name)
    sh.kv("Procedure", prov.get("procedure", ""))
    sh.kv("Recipe SHA-256", prov.get("recipe_sha256", ""))
    sh.kv("Rounds (N)", n, INT)
    sh.kv("Round tolerance", tol)
    if src is not None:
        sh.kv("Averaging step", f"{src.id}: {mark(src.outcome)}")
    wf = WARN_FRACTION
    if tol is not None:
        sh.kv("Decision rule", f"max |deviation| <= {tol:g} mm per axis passes; over {wf:g} x "
              f"{tol:g} mm warns; over {tol:g} mm fails")
    sh.skip()
    sh.caption(f"{_table_name(name)}. Nominal X, Y, Z = mean of the N rounds in the assembly "
               "frame; max |dX| = largest |deviation of one round from that mean| per axis (mm)")
    hdr = sh.header(["Point", "X", "Y", "Z", "max |dX|", "max |dY|", "max |dZ|", "Outcome"])
    sh.repeat = (hdr, hdr)
    max_dev = prov.get("max_dev") or {}
    for p, xyz in points.items():
        dev = max_dev.get(p) or [None, None, None]
        worst = max((d for d in dev if d is not None), default=None)
        outcome = "" if tol is None or worst is None else judge_limit(worst, tol)
        sh.line([p, *xyz[:3], *dev[:3], mark(outcome)],
                [None, MM_COORD, MM_COORD, MM_COORD, MM, MM, MM], outcome=outcome)
    sh.skip()
    stated.field_uncertainty(sh, data, name, _table_name(name))
    sh.skip()
    mine = [d for d in data.decisions if d.procedure == prov.get("procedure")]
    decisions_table(sh, mine, "Exclusions and accepted deviations of this procedure",
                    FIELD_DECISION_SPANS)


CONS_WIDTHS = (18, 9, 14, 14, 14, 14, 14, 14, 14, 17)  # landscape: 142 units


def consistency(sh: Sheet, data) -> None:
    """Tables 5-7: the check points from outside, from inside per method, their differences;
    the charts with their tolerance lines."""

    sh.widths(*CONS_WIDTHS)
    sh.title("Consistency check: inside vs outside (tables 5-7)")
    runs = [s for s in data.steps if s.kind == "consistency" and s.result.get("methods")]
    coords = [MM_COORD, MM_COORD, MM_COORD, MM, MM, MM]
    for s in runs:
        res = s.result
        methods = res["methods"]
        sh.kv("Procedure / step", f"{s.procedure} / {s.id}")
        sh.kv("Outcome", mark(s.outcome))
        sh.kv("Mean tolerance (mean_tol)", res.get("mean_tol"))
        sh.kv("Mutual tolerance (all_tol)", res.get("all_tol"))
        sh.kv("Decision rule", res.get("rule", ""))
        if res.get("skipped"):
            sh.kv("Skipped methods (no field)", ", ".join(res["skipped"]))
        sh.skip()
        first = next(iter(methods.values()))
        sh.caption("Table 5: check points measured from outside: X, Y, Z = mean of the rounds "
                   "(assembly frame); max |dX| = largest |deviation of a round from it| (mm)")
        spans5 = ((1, 2), (3, 3), (4, 4), (5, 5), (6, 6), (7, 7), (8, 8))
        sh.theader(["Point", "X", "Y", "Z", "max |dX|", "max |dY|", "max |dZ|"], spans5)
        for p, v in first["points"].items():
            sh.tline([p, *v["mean_out"], *(v.get("max_dev_out") or [None] * 3)], spans5,
                     [None, *coords])
        sh.skip()
        sh.caption("Table 6: check points measured from inside, per inner-field method: X, Y, Z "
                   "= mean of the rounds; max |dX| = largest |deviation of a round from it| (mm)")
        sh.header(["Method", "Point", "X", "Y", "Z", "max |dX|", "max |dY|", "max |dZ|"])
        for m, mv in methods.items():
            for p, v in mv["points"].items():
                sh.line([m, p, *v["mean_in"], *(v.get("max_dev_in") or [None] * 3)],
                        [None, None, *coords])
        sh.skip()
        sh.caption("Table 7: differences inside - outside per method and point: mean dX = mean "
                   "inside minus mean outside (signed); max mutual dX = largest difference among "
                   "all inside and outside measurements (mm)")
        spans7 = [(i, i) for i in range(1, 9)] + [(9, 10)]
        sh.theader(["Method", "Point", "mean dX", "mean dY", "mean dZ", "max mutual dX",
                    "max mutual dY", "max mutual dZ", "Outcome (failed axes)"], spans7)
        for m, mv in methods.items():
            for p, v in mv["points"].items():
                bad = [ax for ax, o in zip(AXES, v.get("outcome_axes") or ()) if o != "pass"]
                out = mark(v["outcome"]) + (f" ({', '.join(bad)})" if bad else "")
                sh.tline([m, p, *v["mean_diff"], *v["max_diff"], out], spans7,
                         outcome=v["outcome"])
        sh.skip()
        sh.caption("Outcome per method (its check points and its inside best fits)")
        spans = ((1, 1), (2, 3), (4, 10))
        sh.theader(["Method", "Outcome", "Inside best fits (round: outcome, RMS)"], spans)
        for m, mv in methods.items():
            fits = "; ".join(f"round {f.get('round')}: {f.get('outcome')}, RMS {g(f.get('rms'))} mm"
                             for f in mv.get("fits") or [])
            sh.tline([m, mark(mv["outcome"]), fits], spans, outcome=mv["outcome"])
        sh.skip()
        stated.consistency_en(sh, res)
        stated.method_agreement(sh, res)
        mine = [d for d in data.decisions if d.procedure == s.procedure]
        decisions_table(sh, mine, "Exclusions and accepted deviations of this procedure",
                        ((1, 2), (3, 3), (4, 5), (6, 6), (7, 7), (8, 10)))
        sh.skip()
        add_charts(sh, methods, as_float(res.get("mean_tol")), as_float(res.get("all_tol")))


def has_consistency(data) -> bool:
    return any(s.kind == "consistency" and s.result.get("methods") for s in data.steps)


SELFCAL_WIDTHS = (34, 20, 20, 20)  # portrait: 94 units
E_FMT = "0.000000E+00"


def selfcal(sh: Sheet, data) -> None:
    """Station self-calibration: layout verdict, coordinates, sigmas by each propagation,
    distance residuals."""
    sh.widths(*SELFCAL_WIDTHS)
    runs = [s for s in data.steps if s.kind == "selfcal" and s.result.get("points")]
    sh.title("Multilateration station self-calibration")
    for s in runs:
        res = s.result
        sh.kv("Procedure / step", f"{s.procedure} / {s.id}")
        sh.kv("Outcome", mark(s.outcome))
        sh.kv("Method", res.get("method", ""))
        sh.kv("Degrees of freedom", res.get("dof"), INT)
        sh.kv("Distance sigma (default)", res.get("sigma_d"))
        sh.kv("Decision rule", f"largest |computed - measured distance| <= "
              f"{g(res.get('residual_tol'))} mm passes; over {WARN_FRACTION:g} x that warns; "
              "over it fails")
        sh.skip()
        v = res.get("layout_verdict") or {}
        sh.caption("Layout verdict (" + str(v.get("criterion", "")) + ")")
        sh.kv("Verdict", v.get("text") or v.get("reason", ""))
        std = v.get("standard") or {}
        if std:
            sh.header(["Layout", "Variance sum (mm^2)", "Inner-constraint trace (mm^2)"])
            for name, c in std.items():
                sh.line([name, c["variance_sum_mm2"], c["inner_trace_mm2"]],
                        [None, E_FMT, E_FMT], wrap=(1,))
        sh.skip()
        sh.caption("Station coordinates, datum 3-2-1 (M1 origin, M2 on +x, M3 in the xy plane, "
                   "M4 above), mm")
        sh.header(["Station", "X", "Y", "Z"])
        for name, xyz in res["points"].items():
            sh.line([name, *xyz], [None, MM_COORD, MM_COORD, MM_COORD])
        sh.skip()
        for method, sig in (res.get("sigma") or {}).items():
            sh.caption(f"Standard uncertainty by {method} propagation, mm "
                       f"(variance sum {g(res['variance_sum'][method])} mm^2)")
            sh.header(["Station", "sX", "sY", "sZ"])
            for name, val in sig.items():
                sh.line([name, *val], [None, MM, MM, MM])
            sh.skip()
        sh.kv("Inner-constraint trace (mm^2)", res.get("inner_constraint_trace"), E_FMT)
        sh.skip()
        sh.caption("Distance residuals: computed minus measured distance, mm")
        hdr = sh.header(["Pair", "Residual"])
        sh.repeat = sh.repeat or (hdr, hdr)
        for pair, r in (res.get("residuals") or {}).items():
            sh.line([pair, r], [None, MM])
        sh.skip()
        mine = [d for d in data.decisions if d.procedure == s.procedure]
        decisions_table(sh, mine, "Exclusions and accepted deviations of this procedure",
                        ((1, 1), (2, 3), (4, 4)))
        sh.skip(2)
