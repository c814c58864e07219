"""The report's statements of uncertainty and risk (docs/report.md, docs/uncertainty.md):
sigma and U (k = 2) per published point, En and the inner methods' agreement on the
Consistency sheet, and the decision rule and false-fail risks on the Summary.

Every number comes from the store as the run wrote it: the field's provenance (through
``ReportData.uncertainty``, the accessor of ``run --json``), the consistency step's values and
the run's risk object (``ReportData.risk``); nothing is computed again here.
"""

from __future__ import annotations

from fieldcal.report.workbook import MM, Sheet

AXES = ("x", "y", "z")
K_EXPANDED = 2.0   # U = k sigma, k = 2 (docs/uncertainty.md)
EN_FMT = "0.00"
PCT = "0.00%"
ARCS = '0.0" arcsec"'
RULE_WORDS = {
    "simple": "simple (ISO 14253-1 without a guard band: a value within its limit conforms)",
    "guarded": ("guarded (ISO 14253-1: |d| + U <= limit conforms, |d| - U > limit does not, "
                "inconclusive between; U = 2 u, on the consistency check's mean differences)"),
}


def field_uncertainty(sh: Sheet, data, name: str, table: str) -> None:
    """Per point sigma x, y, z and U x, y, z (k = 2) of the published field, in mm."""
    unc = data.uncertainty.get(name)
    if unc is None:
        sh.kv("Uncertainty", "not stated: " + data.unstated.get(name, "instrument model unknown"))
        return
    sh.caption(f"{table}, stated uncertainty: sigma = standard uncertainty (k = 1) per axis of "
               "the nominal coordinates (field frame); U = 2 sigma, expanded (k = 2), mm")
    hdr = sh.header(["Point", "sigma x", "sigma y", "sigma z", "U x (k=2)", "U y (k=2)",
                     "U z (k=2)"])
    sh.repeat = sh.repeat or (hdr, hdr)
    for p in data.fields[name]:
        s = (unc.get(p) or {}).get("sigma")
        if s is None:
            sh.line([p, "not stated"])
            continue
        sh.line([p, *s[:3], *(K_EXPANDED * v for v in s[:3])], [None] + [MM] * 6)


def consistency_en(sh: Sheet, res: dict) -> None:
    """En per method, check point and axis (the tolerances decide the step; En is beside them)."""
    methods = res.get("methods") or {}
    rows = [(m, p, v) for m, mv in methods.items() for p, v in mv["points"].items() if "En" in v]
    if not rows:
        sh.kv("En", "not stated: " + _why(methods))
        return
    sh.caption("Table 8: En per method, check point and axis: En = |mean inside - mean outside| "
               "/ sqrt(U_in^2 + U_out^2), U = 2 sigma (k = 2); En <= 1 agrees. Beside the "
               "tolerances, which decide the step (sigma in mm, En no unit)")
    if res.get("en_rule"):
        sh.note(str(res["en_rule"]))
    spans = [(i, i) for i in range(1, 9)] + [(9, 10)]
    sh.theader(["Method", "Point", "En x", "En y", "En z", "sigma inside x", "sigma inside y",
                "sigma inside z", "Outcome (axes with En > 1)"], spans)
    for m, p, v in rows:
        en = v["En"]
        axes = v.get("outcome_en_axes") or ["pass" if e <= 1 else "fail" for e in en]
        bad = [ax for ax, o in zip(AXES, axes) if o != "pass"]
        sh.tline([m, p, *en, *(v.get("u_in") or [None] * 3),
                  f"EN > 1 ({', '.join(bad)})" if bad else "pass"], spans,
                 [None, None, EN_FMT, EN_FMT, EN_FMT, MM, MM, MM], outcome="warn" if bad else None)
    sh.skip()
    first = next(iter(methods.values()))["points"]
    sh.caption("Table 8a: standard uncertainty (k = 1) of the mean outside per check point, mm "
               "(the same for every method)")
    spans = ((1, 2), (3, 3), (4, 4), (5, 5))
    sh.theader(["Point", "sigma outside x", "sigma outside y", "sigma outside z"], spans)
    for p, v in first.items():
        sh.tline([p, *(v.get("u_out") or [None] * 3)], spans, [None, MM, MM, MM])
    sh.skip()


def method_agreement(sh: Sheet, res: dict) -> None:
    """The inner-field methods against each other: the joint test per pair, then per point."""
    agreement = res.get("method_agreement") or {}
    if not agreement:
        return
    sh.caption("Table 9: agreement of the inner-field methods per pair: d2 = squared Mahalanobis "
               "distance of all differences (correlations kept) against the chi-square limit "
               "(1 % false-fail)")
    spans = ((1, 3), (4, 4), (5, 5), (6, 6), (7, 7), (8, 10))
    sh.theader(["Pair", "d2", "Degrees of freedom", "Limit", "False-fail", "Outcome"], spans)
    for pair, r in agreement.items():
        j = r.get("joint") or {}
        if not j.get("stated"):
            sh.tline([pair, "not stated: " + str(j.get("note", ""))], ((1, 3), (4, 10)))
            continue
        sh.tline([pair, j["d2"], j["dof"], j["limit"], j["false_fail"], _mark(j["outcome"])],
                 spans, [None, "0.00", "0", "0.00", PCT], outcome=j["outcome"])
    sh.skip()
    sh.caption("Table 10: method differences per point and axis (second method minus first, mm) "
               "and their En (U = 2 sigma of each field; the joint test of table 9 decides)")
    spans = [(1, 2), (3, 3), (4, 4), (5, 5), (6, 6), (7, 7), (8, 8), (9, 9), (10, 10)]
    sh.theader(["Pair", "Point", "d x", "d y", "d z", "En x", "En y", "En z", "Outcome"], spans)
    for pair, r in agreement.items():
        for p, v in (r.get("points") or {}).items():
            en = v.get("En")
            bad = [ax for ax, e in zip(AXES, en or ()) if e > 1]
            o = "not stated" if en is None else f"EN > 1 ({', '.join(bad)})" if bad else "pass"
            sh.tline([pair, p, *v["diff"], *(en or [None] * 3), o], spans,
                     [None, None, MM, MM, MM, EN_FMT, EN_FMT, EN_FMT], outcome="warn" if bad else None)
    sh.skip()


def level_checks(sh: Sheet, data) -> None:
    """Each levelled station's level against the vertical of the field it was located on
    (a locate step or a consistency method): angle, its standard uncertainty, the limit."""
    rows = []
    for s in data.steps:
        res = s.result if isinstance(s.result, dict) else {}
        if res.get("level_check"):
            rows.append((f"{s.procedure}:{s.id}", res["level_check"]))
        for m, mv in (res.get("methods") or {}).items():
            if mv.get("level_check"):
                rows.append((f"{s.procedure}:{s.id}:{m}", mv["level_check"]))
    if not rows:
        return
    sh.caption("Level against the field's vertical: angle between a station's level (carried into "
               "the field by its best fit) and the field's vertical; fails over the chi-square "
               "limit at 1 % false-fail (arcsec)")
    spans = ((1, 2), (3, 3), (4, 4), (5, 5), (6, 6), (7, 7), (8, 8))
    sh.theader(["Step", "Station", "Field", "Angle", "u (k = 1)", "Limit", "Outcome"], spans)
    for where, lc in rows:
        if not lc.get("stated"):
            sh.tline([where, lc.get("station", ""), "not stated: " + str(lc.get("note", ""))],
                     ((1, 2), (3, 3), (4, 8)))
            continue
        o = lc.get("outcome", "")
        sh.tline([where, lc["station"], lc.get("field", ""), lc["angle_arcsec"], lc["u_arcsec"],
                  lc["limit_arcsec"], _mark(o)], spans, [None, None, None, ARCS, ARCS, ARCS],
                 outcome=o)


def summary_risk(sh: Sheet, data) -> None:
    """The decision rule in force, each tolerance's false-fail probability, the campaign's."""
    risk = data.risk or {}
    sh.caption("Decision rule in force and the false-fail risk of each tolerance (the chance that "
               "an honest campaign with this instrument and geometry fails it)")
    rule = risk.get("decision_rule", "simple")
    sh.kv("Decision rule", RULE_WORDS.get(rule, rule))
    tols = risk.get("tolerances") or {}
    if tols:
        sh.kv("Campaign false-fail risk", risk.get("campaign_false_fail"), PCT)
        sh.kv("Combined as", risk.get("combination", ""))
        spans = ((1, 3), (4, 5), (6, 6), (7, 8))
        sh.theader(["Tolerance (procedure:step[:method])", "Limits", "Limit set by",
                    "False-fail probability"], spans)
        for key, v in tols.items():
            sh.tline([key, v.get("tolerance") or "", "auto" if v.get("auto") else "recipe",
                      v["false_fail"]], spans, [None, None, None, PCT])
    else:
        sh.kv("Campaign false-fail risk", "not stated: no tolerance states its risk")
    if risk.get("not_stated"):
        sh.kv("Tolerances without a stated risk", ", ".join(risk["not_stated"]))
    sh.skip()
    level_checks(sh, data)


def _why(methods: dict) -> str:
    for mv in methods.values():
        note = (mv.get("uncertainty") or {}).get("note")
        if note:
            return str(note)
    return "instrument model unknown"


def _mark(o: str) -> str:
    o = str(o or "")
    return o.upper() if o in ("fail", "warn") else o
