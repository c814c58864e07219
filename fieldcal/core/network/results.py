"""An adjustment's results as plain rows (JSON-ready): stations, points, observations and
outliers; lengths mm, angles arcsec (docs/network.md). Shared by ``fieldcal adjust``
(fieldcal/network/report.py) and the ``adjust`` recipe step."""

from __future__ import annotations

import numpy as np

from fieldcal.core.instrument import ARCSEC
from fieldcal.core.network.model import LEVELLED

ANGLE_KINDS = ("hz", "v", "level_x", "level_y")


def _unit(kind: str) -> float:
    return 1.0 / ARCSEC if kind in ANGLE_KINDS else 1.0


def _f(x):
    x = float(x)
    return x if np.isfinite(x) else None


def station_rows(res) -> list[dict]:
    net = res.network
    out = []
    counts = np.bincount(net.shots.station[res.active], minlength=len(net.stations))
    for i, spec in enumerate(net.stations):
        C = res.stations_cov[i]
        pos = np.sqrt(np.clip(np.diag(C)[:3], 0, None))
        if spec.kind == LEVELLED:
            rot = [0.0, 0.0, float(np.sqrt(max(C[3, 3], 0.0)) / ARCSEC)]
        else:
            rot = (np.sqrt(np.clip(np.diag(C)[3:6], 0, None)) / ARCSEC).tolist()
        R = res.state.R[i]
        row = {"name": spec.name, "position": res.state.c[i].tolist(), "rotation": R.tolist(),
               "levelled": spec.kind == LEVELLED, "sigma_position": pos.tolist(), "sigma_rotation_arcsec": rot,
               "kind": spec.kind, "shots": int(counts[i]),
               "tilt_arcsec": float(np.arccos(np.clip(R[2, 2], -1, 1)) / ARCSEC)}
        if spec.range_scale:
            row["range_scale_ppm"] = float(res.state.scale[i] * 1e6)
            row["sigma_range_scale_ppm"] = float(np.sqrt(max(C[-1, -1], 0.0)) * 1e6)
        out.append(row)
    return out


def point_rows(res) -> list[dict]:
    net = res.network
    cov = res.points_cov
    ell = res.ellipsoids_95()
    act = res.active
    pairs = np.unique(np.column_stack([net.shots.point[act], net.shots.station[act]]), axis=0)
    n_st = np.bincount(pairs[:, 0], minlength=len(net.point_names))
    return [{"name": n, "xyz": res.points_xyz[j].tolist(), "cov": cov[j].tolist(),
             "sigma": np.sqrt(np.clip(np.diag(cov[j]), 0, None)).tolist(), "ellipsoid_95": ell[j].tolist(),
             "stations": int(n_st[j])} for j, n in enumerate(net.point_names)]


def observation_rows(res) -> list[dict]:
    r = res.rows
    out = []
    for i, kind in enumerate(r["kind"]):
        u = _unit(kind)
        out.append({"station": r["station"][i], "point": r["point"][i], "kind": kind,
                    "residual": _f(r["residual"][i] * u), "w": _f(r["w"][i]), "redundancy": _f(r["redundancy"][i]),
                    "mdb": _f(r["mdb"][i] * u), "outlier": bool(r["outlier"][i]),
                    "tau": _f(r["tau"][i]), "estimated_error": _f(r["estimated_error"][i] * u),
                    "mdb_effect_mm": _f(r["mdb_effect_mm"][i]), "removed": bool(r["removed"][i]),
                    "where": r["where"][i]})
    return out


def outlier_rows(res) -> list[dict]:
    out = []
    for rm in res.removed:
        out.append({"station": rm["station"], "point": rm["point"], "kind": rm["kind"], "w": rm["w"],
                    "estimated_error": rm["estimated_error"] * _unit(rm["kind"]), "removed": True,
                    "where": rm["where"]})
    r = res.rows
    for i in np.flatnonzero(res.flagged()):
        kind = r["kind"][i]
        out.append({"station": r["station"][i], "point": r["point"][i], "kind": kind, "w": float(r["w"][i]),
                    "estimated_error": float(r["estimated_error"][i] * _unit(kind)), "removed": False,
                    "where": r["where"][i]})
    return out
