"""The result sheets: Summary, the field sheets (seed tables 1-4) and Consistency (5-7)."""

from __future__ import annotations

from fieldcal.core.tolerance import WARN_FRACTION, judge_limit
from fieldcal.report.workbook import INT, MM, MM_COORD, Sheet

AXES = ("x", "y", "z")
NOT_JUDGED = "recorded, not judged"
from fieldcal.procedure.verdict import RULE as VERDICT_RULE  # noqa: E402 - the one verdict rule


def _f(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def _g(v) -> str:
    f = _f(v)
    return f"{f:g}" if f is not None else "?"


def rule_of(step) -> tuple[str, float | None, float | None, str]:
    """(what is compared, tolerance 1 mm, tolerance 2 mm, the decision rule) of a step: the
    step kind's own rule (fieldcal/procedure/kinds), else the rule recorded with its result."""
    from fieldcal.procedure import kinds

    kind = kinds.get(step.kind)
    ruled = kind.rule(step.spec, step.result) if kind is not None else None
    if ruled is not None:
        return ruled
    if "rule" in step.result:
        return step.kind, None, None, str(step.result["rule"])
    return "", None, None, NOT_JUDGED


def summary(sh: Sheet, data, branding) -> None:
    sh.title(branding.title)
    if branding.company:
        sh.text(2, 1, branding.company, bold=True)
    if branding.logo is not None:
        _logo(sh, branding.logo)
    sh.caption("Report")
    rows = [("Report id", data.report_id), ("Supersedes", data.supersedes or "none"),
            ("Reason for amendment", data.reason or ""), ("Campaign", data.campaign),
            ("Site", data.site), ("Operator id", data.operator[0]),
            ("Operator", data.operator[1]), ("Instrument", data.instrument[0]),
            ("Instrument serial", data.instrument[1]),
            ("Software", f"fieldcal {data.tool_version}"),
            ("Overall verdict", data.verdict_text or data.verdict.upper()), ("Verdict rule", VERDICT_RULE),
            ("Audit-chain head (basis)", data.basis_head)]
    rows += [(k.capitalize() + " (UTC)", v) for k, v in data.dates.items()]
    rows += list(branding.cover_fields)
    for k, v in rows:
        sh.line([k, v])
        sh.text(sh.row - 1, 1, k, bold=True)
    sh.skip()
    sh.caption("Procedures run (recipe name, version and SHA-256 of the recipe file)")
    sh.header(["Procedure", "Version", "Title", "Recipe SHA-256", "SHA-256 at run time", "Note"])
    for p in data.procedures:
        note = ("" if p.run_sha256 in (None, p.sha256)
                else "the recipe file changed since the run that published its field")
        sh.line([p.name, p.version, p.title, p.sha256, p.run_sha256 or "", note],
                [None, INT])
    sh.skip()
    sh.caption("Steps, their outcome and the decision rule of every pass/fail")
    sh.header(["Procedure", "Step", "Kind", "Outcome", "Compared", "Tolerance 1", "Tolerance 2",
               "Decision rule", "Message", "Run at (UTC)"])
    for s in data.steps:
        what, t1, t2, rule = rule_of(s)
        sh.line([s.procedure, s.id, s.kind, s.outcome, what, t1, t2, rule, s.message,
                 s.created_at])
    sh.note("Tolerance 1 / 2: round_tol, or rms_tol / max_tol of a best fit, or mean_tol / "
            "all_tol of the consistency check, in mm.")
    if branding.footer:
        sh.skip()
        sh.note(branding.footer)
    sh.widths(26, 22, 18, 18, 30, 13, 13, 60, 60, 28)


def _logo(sh: Sheet, path) -> None:
    from fieldcal.errors import InputError

    try:
        from openpyxl.drawing.image import Image
        img = Image(str(path))
    except ImportError:
        raise InputError("the report template names a logo, which needs Pillow",
                         context=str(path), hint="pip install pillow, or set logo: null") from None
    except Exception as exc:  # noqa: BLE001 - Pillow's many errors on a bad image
        raise InputError(f"cannot read the logo: {exc}", context=str(path)) from None
    sh.ws.add_image(img, "H1")


def field_sheets(data) -> list[tuple[str, str]]:
    """(field name, sheet title) in order: external, the inner methods, any others."""
    names = list(data.fields)
    ext = [n for n in names if n == "external"]
    inner = [n for n in names if n.startswith("inner/")]
    rest = [n for n in names if n not in ext and n not in inner and not n.startswith("multilateration/")]
    return ([(n, "External field") for n in ext]
            + [(n, "Inner " + n.split("/", 1)[1]) for n in inner]
            + [(n, "Field " + n) for n in rest])


def field_sheet(sh: Sheet, data, name: str) -> None:
    prov = data.provenance.get(name, {})
    points = data.fields[name]
    src = data.step(prov.get("procedure", ""), prov.get("source_step", ""))
    tol = _f(src.result.get("round_tol")) if src else None
    n = prov.get("rounds")
    table = ("Table 1: external field" if name == "external" else
             f"Inner field, method {name.split('/', 1)[1]}" if name.startswith("inner/") else
             f"Field {name}")
    sh.title(f"{table}: ERS nominal coordinates and round deviations")
    sh.line(["Field", name])
    sh.line(["Procedure", prov.get("procedure", "")])
    sh.line(["Recipe SHA-256", prov.get("recipe_sha256", "")])
    sh.line(["Rounds (N)", n], [None, INT])
    sh.line(["Round tolerance", tol])
    sh.skip()
    sh.caption("Nominal = mean of the N rounds (assembly frame); max |deviation| of the rounds "
               "from the mean per axis")
    sh.header(["Point", "X", "Y", "Z", "max |dX|", "max |dY|", "max |dZ|", "Outcome"])
    max_dev = prov.get("max_dev") or {}
    wf = WARN_FRACTION
    for p, xyz in points.items():
        dev = max_dev.get(p) or [None, None, None]
        worst = max((d for d in dev if d is not None), default=None)
        outcome = "" if tol is None or worst is None else judge_limit(worst, tol)
        sh.line([p, *xyz[:3], *dev[:3], outcome],
                [None, MM_COORD, MM_COORD, MM_COORD, MM, MM, MM])
    sh.skip()
    if tol is not None:
        sh.note(f"Decision rule: max |deviation| <= {tol:g} mm per axis passes; over "
                f"{wf:g} x {tol:g} mm warns; over {tol:g} mm fails.")
    sh.widths(16, 16, 16, 16, 14, 14, 14, 10)


def consistency(sh: Sheet, data) -> None:
    from fieldcal.report.chart import add_charts

    sh.title("Consistency check: inside vs outside (tables 5-7)")
    runs = [s for s in data.steps if s.kind == "consistency" and s.result.get("methods")]
    if not runs:
        sh.note("No consistency check has been run in this campaign.")
        return
    for s in runs:
        res = s.result
        methods = res["methods"]
        sh.line(["Procedure / step", f"{s.procedure} / {s.id}"])
        sh.line(["Outcome", s.outcome])
        sh.line(["Mean tolerance (mean_tol)", res.get("mean_tol")])
        sh.line(["Mutual tolerance (all_tol)", res.get("all_tol")])
        sh.line(["Decision rule", res.get("rule", "")])
        if res.get("skipped"):
            sh.line(["Skipped methods (no field)", ", ".join(res["skipped"])])
        sh.skip()
        first = next(iter(methods.values()))
        sh.caption("Table 5: check points measured from outside: mean of the rounds and the max "
                   "|deviation| of the rounds from it per axis")
        sh.header(["Point", "X", "Y", "Z", "max |dX|", "max |dY|", "max |dZ|"])
        for p, v in first["points"].items():
            sh.line([p, *v["mean_out"], *(v.get("max_dev_out") or [None] * 3)],
                    [None, MM_COORD, MM_COORD, MM_COORD, MM, MM, MM])
        sh.skip()
        sh.caption("Table 6: check points measured from inside, per inner-field method: mean and max "
                   "|deviation| of the rounds")
        sh.header(["Method", "Point", "X", "Y", "Z", "max |dX|", "max |dY|", "max |dZ|"])
        for m, mv in methods.items():
            for p, v in mv["points"].items():
                sh.line([m, p, *v["mean_in"], *(v.get("max_dev_in") or [None] * 3)],
                        [None, None, MM_COORD, MM_COORD, MM_COORD, MM, MM, MM])
        sh.skip()
        sh.caption("Table 7: differences inside - outside per method, point and axis")
        sh.header(["Method", "Point", "mean dX", "mean dY", "mean dZ", "|mean dX|", "|mean dY|",
                   "|mean dZ|", "max mutual dX", "max mutual dY", "max mutual dZ",
                   "X", "Y", "Z", "Outcome"])
        for m, mv in methods.items():
            for p, v in mv["points"].items():
                sh.line([m, p, *v["mean_diff"], *v["abs_mean_diff"], *v["max_diff"],
                         *v["outcome_axes"], v["outcome"]])
        sh.text(sh.row, 1, "Method outcome (points and the inside best fits):", bold=True)
        sh.row += 1
        for m, mv in methods.items():
            sh.line([m, mv["outcome"]])
        sh.skip()
        add_charts(sh, methods)
        sh.skip()
    sh.widths(26, 14, 14, 14, 14, 14, 14, 14, 14, 14, 14, 8, 8, 8, 10)


def selfcal(sh: Sheet, data) -> None:
    """Station self-calibration: coordinates, sigmas by each propagation, residuals, layout verdict."""
    runs = [s for s in data.steps if s.kind == "selfcal" and s.result.get("points")]
    sh.title("Multilateration station self-calibration (domain.md §8)")
    for s in runs:
        res = s.result
        sh.line(["Procedure / step", f"{s.procedure} / {s.id}"])
        sh.line(["Outcome", s.outcome])
        sh.line(["Method", res.get("method", "")])
        sh.line(["Degrees of freedom", res.get("dof")], [None, INT])
        sh.line(["Distance sigma (default)", res.get("sigma_d")])
        sh.line(["Decision rule", f"largest |computed - measured distance| <= {_g(res.get('residual_tol'))} mm "
                 f"passes; over {WARN_FRACTION:g} x that warns; over it fails"])
        sh.skip()
        sh.caption("Station coordinates, datum 3-2-1 (M1 origin, M2 on +x, M3 in the xy plane, M4 above), mm")
        sh.header(["Station", "X", "Y", "Z"])
        for name, xyz in res["points"].items():
            sh.line([name, *xyz], [None, MM_COORD, MM_COORD, MM_COORD])
        sh.skip()
        for method, sig in (res.get("sigma") or {}).items():
            sh.caption(f"Standard uncertainty by {method} propagation, mm "
                       f"(variance sum {_g(res['variance_sum'][method])} mm^2)")
            sh.header(["Station", "sX", "sY", "sZ"])
            for name, v in sig.items():
                sh.line([name, *v], [None, MM, MM, MM])
            sh.skip()
        sh.line(["Inner-constraint trace (mm^2)", res.get("inner_constraint_trace")], [None, "0.000000E+00"])
        sh.skip()
        sh.caption("Distance residuals (computed - measured), mm")
        sh.header(["Pair", "Residual"])
        for pair, r in (res.get("residuals") or {}).items():
            sh.line([pair, r], [None, MM])
        sh.skip()
        v = res.get("layout_verdict") or {}
        sh.caption("Layout verdict (" + str(v.get("criterion", "")) + ")")
        sh.line(["Verdict", v.get("text") or v.get("reason", "")])
        for name, c in (v.get("standard") or {}).items():
            sh.line([f"{name}: variance sum / inner trace (mm^2)", c["variance_sum_mm2"], c["inner_trace_mm2"]],
                    [None, "0.000000E+00", "0.000000E+00"])
        sh.skip(2)
    sh.widths(36, 18, 18, 18)
