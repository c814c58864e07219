"""Results of ``fieldcal adjust``: the --json object (a contract), CSV files and rich tables.

Lengths mm, covariances mm^2 (a priori, sigma0 = 1), angle residuals and MDBs in arcsec,
distance residuals in mm; the frame is the datum's (docs/network.md).
"""

from __future__ import annotations

import csv
import io
import os
import sys

import numpy as np

from fieldcal import __version__
from fieldcal.core.instrument import ARCSEC
from fieldcal.core.network.problem import rotation_defect
from fieldcal.core.network.results import ANGLE_KINDS, observation_rows, outlier_rows, point_rows, station_rows
from fieldcal.core.network.stats import K95_3D
from fieldcal.fileio import atomic_write
from fieldcal.io.csvout import safe_cell


def diagnostics(res, bins: int = 4) -> dict:
    """RMS of Baarda w per observable in range and zenith-angle quartiles of the shots still used.

    About 1 everywhere when the instrument model fits; a trend with range or V exposes a wrong
    term (a transverse term too small shows as angle w growing at short range)."""
    net = res.network
    act = np.flatnonzero(res.active)
    r = res.rows
    out = {}
    n_act = len(act)
    w = np.asarray(r["w"][:3 * n_act]).reshape(3, n_act)          # shot rows come first: hz, v, d
    for what, values, unit, scale in (("range", net.shots.hvd[act, 2], "m", 1e-3),
                                      ("zenith", net.shots.hvd[act, 1], "deg", 180 / np.pi)):
        if n_act < bins:
            continue
        edges = np.quantile(values, np.linspace(0, 1, bins + 1))
        idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, bins - 1)
        rows = []
        for b in range(bins):
            sel = idx == b
            rows.append({f"{what}_{unit}": [float(edges[b] * scale), float(edges[b + 1] * scale)],
                         "shots": int(sel.sum()),
                         **{f"rms_w_{k}": float(np.sqrt(np.mean(w[c, sel] ** 2))) if sel.any() else None
                            for c, k in enumerate(("hz", "v", "d"))}})
        out[what] = rows
    return out



def datum_defect(res) -> int:
    """What the datum removes: 3 translations and 3 rotations, or 1 (about the vertical) when a station is
    tied to gravity; a missing scale is refused before the adjustment (docs/network.md, "Datum")."""
    return 3 + rotation_defect(res.network.stations)

def to_json(res, loaded) -> dict:
    crit = res.critical
    stations = {}
    for row in station_rows(res):
        name = row.pop("name")
        stations[name] = row
    points = {}
    for row in point_rows(res):
        name = row.pop("name")
        points[name] = row
    return {
        "network": res.network.name, "converged": res.converged, "iterations": res.iterations,
        "sigma0": res.sigma0, "dof": res.dof, "global_test": res.global_test,
        "datum": {"kind": res.datum_kind, "points": res.datum_points, "reference_station": res.reference,
                  "defect": datum_defect(res)},
        "points": points, "stations": stations, "observations": observation_rows(res),
        "outliers": outlier_rows(res),
        "critical_values": {"alpha": crit.alpha, "alpha_per_test": crit.alpha_i, "tests": crit.n_tests,
                            "w": crit.w, "tau": crit.tau, "correction": "sidak", "delta0": crit.delta0},
        "instruments": {name: (m.as_dict() if getattr(m, "stated", False) else {"model": m.name, "stated": False})
                        for name, m in loaded.instruments.items()},
        "variance_factors": res.variance_factors,
        "diagnostics": diagnostics(res),
        "ellipsoid_k": K95_3D,
        "units": {"length": "mm", "cov": "mm^2", "angle_residual": "arcsec", "distance_residual": "mm",
                  "covariance_scale": "a priori (sigma0 = 1)"},
        "fieldcal_version": __version__,
    }


def _csv_text(header, rows) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([safe_cell(v) if isinstance(v, str) else ("" if v is None else repr(v) if isinstance(v, float)
                                                              else v) for v in row])
    return buf.getvalue().encode("utf-8")


def write_csv(res, folder: str) -> list[str]:
    """points.csv, stations.csv, observations.csv in ``folder`` (created), atomically."""

    os.makedirs(folder, exist_ok=True)
    pts = point_rows(res)
    p_rows = [[p["name"], *p["xyz"], *p["sigma"], *p["ellipsoid_95"], p["cov"][0][1], p["cov"][0][2],
               p["cov"][1][2], p["stations"]] for p in pts]
    files = []
    path = os.path.join(folder, "points.csv")
    atomic_write(path, _csv_text(["name", "x", "y", "z", "sx", "sy", "sz", "e1_95", "e2_95", "e3_95",
                                  "cov_xy", "cov_xz", "cov_yz", "stations"], p_rows))
    files.append(path)
    s_rows = [[s["name"], s["kind"], *s["position"], *s["sigma_position"], *s["sigma_rotation_arcsec"],
               s["tilt_arcsec"], s.get("range_scale_ppm"), s["shots"]] for s in station_rows(res)]
    path = os.path.join(folder, "stations.csv")
    atomic_write(path, _csv_text(["name", "kind", "x", "y", "z", "sx", "sy", "sz", "s_rx_arcsec", "s_ry_arcsec",
                                  "s_rz_arcsec", "tilt_arcsec", "range_scale_ppm", "shots"], s_rows))
    files.append(path)
    keys = ["station", "point", "kind", "residual", "w", "tau", "redundancy", "mdb", "mdb_effect_mm",
            "estimated_error", "outlier", "removed", "where"]
    o_rows = [[o[k] for k in keys] for o in observation_rows(res)]
    path = os.path.join(folder, "observations.csv")
    atomic_write(path, _csv_text(keys, o_rows))
    files.append(path)
    return files


def render(out, top: int = 20, console=None) -> None:
    """Rich tables on ``console`` (default stdout); wide enough that nothing is cut when piped.
    The CLI passes its own console, which turns a closed pipe into a quiet exit 0."""

    from rich.console import Console
    from rich.table import Table

    res, js = out.result, out.json
    con = console or Console(width=None if sys.stdout.isatty() else 200, highlight=False, soft_wrap=False,
                             no_color=bool(os.environ.get("NO_COLOR")))
    g = js["global_test"]
    con.print(f"Network {js['network']}: {len(js['stations'])} stations, {len(js['points'])} points, "
              f"{len(res.network.shots)} shots, {len(res.network.distances)} distances; "
              f"datum {res.datum_kind} ({len(res.datum_points)} points, defect {datum_defect(res)}"
              f"{', reference ' + res.reference if res.reference else ''}); {res.iterations} iterations")
    style = "green" if g["outcome"] == "pass" else "red"
    lo = "-" if g["lower"] is None else f"{np.sqrt(g['lower'] / max(res.dof, 1)):.3f}"
    hi = "-" if g["upper"] is None else f"{np.sqrt(g['upper'] / max(res.dof, 1)):.3f}"
    con.print(f"sigma0 {res.sigma0:.4f} (accepted {lo} .. {hi}), redundancy {res.dof}, global test "
              f"[{style}]{g['outcome'].upper()}[/{style}]; critical |w| {res.critical.w:.2f} "
              f"(Sidak, {res.critical.n_tests} tests, alpha {res.critical.alpha:g})")
    t = Table(title="Stations (network frame, mm)")
    for c in ("station", "kind", "x", "y", "z", "sx", "sy", "sz", "s_rot (arcsec)", "tilt (arcsec)", "shots"):
        t.add_column(c, justify="left" if c in ("station", "kind") else "right", no_wrap=True)
    for name, s in js["stations"].items():
        t.add_row(name, s["kind"], *(f"{v:.4f}" for v in s["position"]), *(f"{v:.4f}" for v in s["sigma_position"]),
                  "/".join(f"{v:.2f}" for v in s["sigma_rotation_arcsec"]), f"{s['tilt_arcsec']:.1f}",
                  str(s["shots"]))
    con.print(t)
    t = Table(title="Points (mm; ellipsoid semi-axes at 95 %)")
    for c in ("point", "x", "y", "z", "sx", "sy", "sz", "e1", "e2", "e3", "stations"):
        t.add_column(c, justify="left" if c == "point" else "right", no_wrap=True)
    items = list(js["points"].items())
    for name, p in items if len(items) <= 200 else items[:200]:
        t.add_row(name, *(f"{v:.4f}" for v in p["xyz"]), *(f"{v:.4f}" for v in p["sigma"]),
                  *(f"{v:.4f}" for v in p["ellipsoid_95"]), str(p["stations"]))
    con.print(t)
    if len(items) > 200:
        con.print(f"(first 200 of {len(items)} points; all of them with --json or --csv DIR)")
    obs = [o for o in js["observations"] if o["w"] is not None and not o["removed"]]
    obs.sort(key=lambda o: -abs(o["w"]))
    t = Table(title=f"Largest |w| ({min(top, len(obs))} of {len(obs)} observations; residuals arcsec or mm)")
    for c in ("station", "point", "kind", "residual", "at target (um)", "w", "r", "MDB", "flag"):
        t.add_column(c, justify="left" if c in ("station", "point", "kind", "flag") else "right", no_wrap=True)
    dist_of = _target_distance(res)
    for o in obs[:top]:
        at = ""
        if o["kind"] in ("hz", "v") and o["residual"] is not None:
            d, v = dist_of.get((o["station"], o["point"]), (np.nan, np.nan))
            lever = d * abs(np.sin(v)) if o["kind"] == "hz" else d
            at = f"{o['residual'] * ARCSEC * lever * 1000:.1f}"
        elif o["residual"] is not None:
            at = f"{o['residual'] * 1000:.1f}"
        t.add_row(str(o["station"] or "-"), str(o["point"] or "-"), o["kind"], f"{o['residual']:+.4f}",
                  at, f"{o['w']:+.2f}", f"{o['redundancy']:.2f}", "-" if o["mdb"] is None else f"{o['mdb']:.4f}",
                  "OUTLIER" if o["outlier"] else "")
    con.print(t)
    for what, rows in js["diagnostics"].items():
        t = Table(title=f"RMS of w by {what} (about 1 when the instrument model fits)")
        key = next(k for k in rows[0] if k.startswith(what))
        for c in (key.replace("_", " (") + ")", "shots", "Hz", "V", "D"):
            t.add_column(c, justify="right", no_wrap=True)
        for row in rows:
            lo, hi = row[key]
            t.add_row(f"{lo:.1f} - {hi:.1f}", str(row["shots"]),
                      *("-" if row[f"rms_w_{k}"] is None else f"{row[f'rms_w_{k}']:.2f}" for k in ("hz", "v", "d")))
        con.print(t)
    for o in js["outliers"]:
        unit = "arcsec" if o["kind"] in ANGLE_KINDS else "mm"
        verb = "removed" if o.get("removed") else "flagged"
        label = {"hz": "Hz", "v": "V", "d": "D"}.get(o["kind"], o["kind"])
        con.print(f"{verb}: {o['station'] or '-'} -> {o['point']}: {label}"
                  f" w = {o['w']:.1f}, estimated error {o['estimated_error']:+.4f} {unit}")
    if res.variance_factors:
        con.print("variance factors: " + ", ".join(f"{k} {v:.3f}" for k, v in sorted(res.variance_factors.items())))


def _target_distance(res) -> dict:
    net = res.network
    out = {}
    for s, p, (_, v, d) in zip(net.shots.station, net.shots.point, net.shots.hvd):
        out[(net.stations[int(s)].name, net.point_names[int(p)])] = (float(d), float(v))
    return out
