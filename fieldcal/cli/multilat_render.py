"""Rendering for the multilateration commands: rich tables and JSON pieces (no numerics)."""

from __future__ import annotations

import math

from fieldcal.cli._output import console
from fieldcal.core.selfcal_run import PROPAGATION_LABEL


def _fmt(v: float, digits: int = 4) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    return f"{round(float(v), digits) + 0.0:.{digits}f}"


def _table(title: str, right: tuple[str, ...] = (), **kw):
    """A compact rich table (fits 80 columns where it can), with the columns ``right``
    (right-aligned) already added."""
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich import box
    from rich.table import Table

    t = Table(title=title, box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True, **kw)
    for c in right:
        t.add_column(c, justify="right")
    return t


def _notes(con, notes) -> None:
    for n in notes:
        con.print(f"NOTE: {n}", markup=False)


def render_selfcal(obs, result, summaries, mcres, seed, resid, inner, warnings, free_network, sigma_d):
    # lazy import (start-up time): numpy stays off `fieldcal --help`
    import numpy as np

    con = console()
    con.print(f"Self-calibration of {obs.n_stations} stations from {len(obs.d)} distances "
              f"({result.method}, datum 3-2-1; default sigma_d {sigma_d} mm)")
    t = _table("Station coordinates (mm)", right=("station", "x", "y", "z"))
    for k, nm in enumerate(obs.names):
        t.add_row(nm, *(_fmt(v) for v in result.coordinates[k]))
    con.print(t)
    t = _table("Standard uncertainty per coordinate (mm)")
    for c in ("station", "propagation", "sx", "sy", "sz"):
        t.add_column(c, justify="right" if c.startswith("s") and c != "station" else "left")
    for k, nm in enumerate(obs.names[1:], 1):
        for m in summaries:
            t.add_row(nm if m == next(iter(summaries)) else "", m, *(_fmt(v) for v in summaries[m].sigma[k]))
    con.print(t)
    t = _table("Summary (mm^2)")
    t.add_column("propagation")
    t.add_column("sigma_m^2 (eq. 8)", justify="right")
    t.add_column("inner trace", justify="right")
    for m, s in summaries.items():
        t.add_row(m, f"{s.variance_sum:.6g}", "-" if not math.isfinite(s.inner_trace) else f"{s.inner_trace:.6g}")
    con.print(t)
    for m in summaries:
        con.print(f"  {PROPAGATION_LABEL[m]}", markup=False)
    if mcres is not None:
        con.print(f"Monte Carlo: {mcres.n_valid}/{mcres.n} trials, {mcres.generator}, seed {seed}")
    if result.dof > 0:
        t = _table(f"Residuals, computed - observed (mm); dof {result.dof}, s0 {result.s0:.3f}")
        t.add_column("pair")
        t.add_column("residual", justify="right")
        for k, v in resid.items():
            t.add_row(k, f"{v:+.4f}")
        con.print(t)
    if free_network:
        fs = np.sqrt(np.clip(np.diag(result.free_covariance), 0, None)).reshape(-1, 3)
        t = _table(f"Free network (minimum trace {inner:.6g} mm^2)", right=("station", "x", "y", "z", "sx", "sy", "sz"))
        for k, nm in enumerate(obs.names):
            t.add_row(nm, *(_fmt(v) for v in result.free_coordinates[k]), *(_fmt(v) for v in fs[k]))
        con.print(t)
    _notes(con, warnings)


def render_targets(out, note, side):
    con = console()
    t = _table(f"Targets (mm); covariance from {note}", right=("target", "x", "y", "z", "sx", "sy", "sz"))
    for tgt, r in out.items():
        t.add_row(tgt, *(_fmt(v, 3) for v in r["position"]), *(_fmt(v) for v in r["sigma"]))
    con.print(t)
    for tgt, r in out.items():
        res = ", ".join(f"{k} {v:+.4f}" for k, v in r["residuals"].items())
        side_note = f"; mirror solution chosen by side {side}" if r["mirror_resolved_by_side"] else ""
        con.print(f"{tgt}: dof {r['dof']}, s0 {_fmt(r['s0'], 3)}{side_note}; "
                  f"residuals (computed - observed, mm): {res}",
                  markup=False)


def study_json(s):
    lab = s.labels
    return {
        "name": s.layout.name,
        "stations": {nm: s.layout.datum[k] for k, nm in enumerate(s.layout.names)},
        "designed": dict(zip(lab, s.designed)),
        "experiments": [{"mean": dict(zip(lab, e.mean)), "sigma": dict(zip(lab, e.sigma)),
                         "rss": e.rss, "variance_sum": e.variance_sum} for e in s.experiments],
        "sigma": {m: dict(zip(lab, s.unknown_sigma(m))) for m in s.summaries},
        "variance_sum": {m: sm.variance_sum for m, sm in s.summaries.items()},
        "inner_constraint_trace": {m: sm.inner_trace for m, sm in s.summaries.items() if m != "sequential"},
    }


def render_compare(studies, verdicts, notes, sigma_d, seed):
    con = console()
    con.print(f"Layout comparison, sigma_d = {sigma_d} mm, seed {seed}")
    for s in studies:
        ne = len(s.experiments)
        t = _table(f"{s.layout.name}: simulation, {ne} x {s.calibrations} "
                   "calibrations (mm; MVk-des = mean value minus designed)")
        t.add_column("")
        t.add_column("designed", justify="right")
        for k in range(ne):
            t.add_column(f"MV{k + 1}-des", justify="right")
        for k in range(ne):
            t.add_column(f"sigma{k + 1}", justify="right")
        for q, lb in enumerate(s.labels):
            t.add_row(lb, f"{s.designed[q]:.3f}", *(f"{e.mean[q] - s.designed[q]:+.4f}" for e in s.experiments),
                      *(f"{e.sigma[q]:.4f}" for e in s.experiments))
        t.add_row("RSS", "", *(f"{e.rss:.2e}" for e in s.experiments), *([""] * ne))
        t.add_row("s_m^2", "", *([""] * ne), *(f"{e.variance_sum:.2e}" for e in s.experiments))
        con.print(t)
        t = _table(f"{s.layout.name}: analytic sigma (mm), Monte Carlo {s.mc_n} trials")
        t.add_column("")
        for m in s.summaries:
            t.add_column(m, justify="right")
        for q, lb in enumerate(s.labels):
            t.add_row(lb, *(f"{s.unknown_sigma(m)[q]:.4f}" for m in s.summaries))
        t.add_row("sigma_m^2", *(f"{sm.variance_sum:.4g}" for sm in s.summaries.values()))
        t.add_row("inner trace", *("-" if m == "sequential" else f"{sm.inner_trace:.4g}"
                                   for m, sm in s.summaries.items()))
        con.print(t)
    t = _table("Which layout wins (smaller is better)")
    t.add_column("criterion")
    t.add_column("winner")
    t.add_column("by")
    for v in verdicts:
        t.add_row(v.criterion, v.winner, f"{v.margin_pct:.1f} % below {v.runner_up}" if v.runner_up else "-")
    con.print(t)
    _notes(con, notes)


def render_optimize(res, criterion, names):
    con = console()
    t = _table(f"Optimum for {criterion}: {res.value:.6g} {res.unit}",
               right=("station", "x", "y", "z", "datum x", "datum y", "datum z"))
    for k, nm in enumerate(names):
        t.add_row(nm, *(_fmt(v, 1) for v in res.coordinates[k]), *(_fmt(v, 1) for v in res.datum[k]))
    con.print(t)
    t = _table(f"Paper layouts under the same criterion ({res.unit})")
    t.add_column("layout")
    t.add_column("value", justify="right")
    t.add_column("vs optimum", justify="right")
    for nm, v in res.standard.items():
        t.add_row(nm, f"{v:.6g}", f"{round(100 * (v / res.value - 1), 1) + 0.0:+.1f} %")
    con.print(t)
