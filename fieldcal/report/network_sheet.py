"""The Network adjustment sheet (docs/report.md, docs/network.md): one block per ``adjust``
step: the summary (sigma0, redundancy, global test, datum), the stations, the points with
their sigmas and 95 % ellipsoid semi-axes, the named outliers, and the residuals of every shot
still used against its range and its zenith angle V as charts (the data block below them).

Everything is the step's stored values (fieldcal.procedure.kinds.adjust); a step run before
the report's values were stored shows its summary and points only, and says so.
"""

from __future__ import annotations

from fieldcal.report.chart import add_scatter
from fieldcal.report.sheets import mark
from fieldcal.report.workbook import INT, MM, MM_COORD, Sheet

NET_WIDTHS = (22, 12, 14, 14, 14, 11, 11, 11, 10, 10, 8)  # landscape: 137 units
CHART_ROWS = 17   # rows a 7 cm chart covers; two charts a landscape page
ARCS = '0.00" arcsec"'


def has_network(data) -> bool:
    return any(s.kind == "adjust" and s.result.get("points") for s in data.steps)


def network(sh: Sheet, data) -> None:
    sh.widths(*NET_WIDTHS)
    sh.title("Network adjustment: stations, points with 95 % ellipsoids, outliers, residuals")
    for s in [s for s in data.steps if s.kind == "adjust" and s.result.get("points")]:
        _one(sh, s)


def _one(sh: Sheet, s) -> None:
    res = s.result
    g = res.get("global_test") or {}
    sh.kv("Procedure / step", f"{s.procedure} / {s.id}")
    sh.kv("Outcome", mark(s.outcome))
    sh.kv("Published field", res.get("field", ""))
    sh.kv("sigma0 (a posteriori)", res.get("sigma0"), "0.000")
    sh.kv("Redundancy (dof)", res.get("dof"), INT)
    sh.kv("Global test", f"{mark(g.get('outcome', ''))}: chi2 {_g(g.get('chi2'))} within "
          f"[{_g(g.get('lower'))}, {_g(g.get('upper'))}] (two-sided chi-square at the step's alpha)")
    sh.kv("Datum", "free network, inner constraints over " + (", ".join(res.get("datum_points") or [])
                                                             or "all points"))
    sh.kv("Acceptance rule", "passes when the global test passes and no |w| (Baarda, Sidak-corrected) "
          "is above its critical value after data snooping")
    sh.skip()
    stations = res.get("stations") or {}
    ssig = res.get("station_sigma") or {}
    sh.caption("Stations: position in the datum frame (mm) and its standard uncertainty (k = 1, mm)")
    spans = ((1, 1), (2, 2), (3, 3), (4, 4), (5, 5), (6, 6), (7, 7), (8, 8), (9, 9))
    sh.theader(["Station", "Kind", "X", "Y", "Z", "sigma X", "sigma Y", "sigma Z", "Shots used"], spans)
    for name, st in stations.items():
        sg = (ssig.get(name) or {}).get("sigma_position") or [None] * 3
        sh.tline([name, st.get("kind", ""), *st["position"], *sg, (ssig.get(name) or {}).get("shots")],
                 spans, [None, None, MM_COORD, MM_COORD, MM_COORD, MM, MM, MM, INT])
    sh.skip()
    ell = res.get("ellipsoid_95") or {}
    sig = res.get("sigma") or {}
    sh.caption("Points: adjusted X, Y, Z (datum frame, mm); sigma = standard uncertainty (k = 1, "
               "mm); a, b, c = semi-axes of the 95 % confidence ellipsoid (mm), largest first")
    sh.header(["Point", "X", "Y", "Z", "sigma x", "sigma y", "sigma z", "a (95 %)",
                     "b (95 %)", "c (95 %)"])
    for p, xyz in res["points"].items():
        e = sorted(ell.get(p) or [], reverse=True) or ["not stored (run again)", None, None]
        sh.line([p, *xyz, *(sig.get(p) or [None] * 3), *e],
                [None, MM_COORD, MM_COORD, MM_COORD, MM, MM, MM, MM, MM, MM])
    sh.skip()
    _outliers(sh, res)
    _residuals(sh, res)


def _outliers(sh: Sheet, res: dict) -> None:
    out = res.get("outliers")
    if out is None:
        out = [dict(r, removed=True) for r in res.get("removed") or []]
    sh.caption("Outliers named by data snooping (w = Baarda's normalised residual; estimated "
               "error in arcsec for Hz and V, mm for D)")
    if not out:
        sh.kv("Outliers", "none: no observation's |w| is above its critical value")
        sh.skip()
        return
    spans = ((1, 1), (2, 2), (3, 3), (4, 4), (5, 6), (7, 8), (9, 11))
    sh.theader(["Station", "Point", "Observation", "w", "Estimated error", "Action", "Where"], spans)
    for r in out:
        unit = ARCS if r.get("kind") in ("hz", "v", "level_x", "level_y") else MM
        sh.tline([r.get("station") or "-", r.get("point") or "-", r.get("kind", ""), r.get("w"),
                  r.get("estimated_error"), "removed, adjusted again" if r.get("removed") else "flagged",
                  r.get("where", "")], spans, [None, None, None, "0.0", unit], outcome="fail")
    sh.skip()


def _residuals(sh: Sheet, res: dict) -> None:
    shots = res.get("shot_residuals")
    if not shots or not shots.get("range_m"):
        sh.kv("Residuals", "not stored with this step (run it again with this version to chart them)")
        return
    sh.page_break()
    at = sh.row
    sh.row += 2 * CHART_ROWS + 1
    sh.page_break()
    at2 = sh.row
    sh.row += 2 * CHART_ROWS + 1
    sh.page_break()
    sh.caption("Chart data: residual (observed minus adjusted) of every shot still used, against its "
               "range (m) and zenith angle V (deg); Hz and V in arcsec, D in mm")
    head = sh.line(["Station", "Point", "Range", "V", "Hz residual", "V residual", "D residual"],
                   bold=True)
    for i in range(len(shots["range_m"])):
        sh.line([shots["station"][i], shots["point"][i], shots["range_m"][i], shots["zenith_deg"][i],
                 shots["hz_arcsec"][i], shots["v_arcsec"][i], shots["d_mm"][i]],
                [None, None, '0.000" m"', '0.000" deg"', ARCS, ARCS, MM])
    last = sh.row - 1
    add_scatter(sh, at, "Angle residuals against range", "range (m)", "arcsec", 3, [5, 6], head, last)
    add_scatter(sh, at + CHART_ROWS + 1, "Distance residuals against range", "range (m)", "mm", 3, [7],
                head, last)
    add_scatter(sh, at2, "Angle residuals against zenith angle V", "V (deg)", "arcsec", 4, [5, 6], head, last)
    add_scatter(sh, at2 + CHART_ROWS + 1, "Distance residuals against zenith angle V", "V (deg)", "mm", 4,
                [7], head, last)
    sh.skip()


def _g(x) -> str:
    return "n/a" if x is None else f"{x:.4g}"
