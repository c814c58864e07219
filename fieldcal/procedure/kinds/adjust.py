"""``adjust``: every station and point of the recipe's measure steps in one network adjustment,
published as a field with its covariance (docs/network.md).

Each round of each measure step is one set of shots of its station (Hz, V, D from the
station-frame coordinates); a station with a level step is levelled (or level-observed when
the instrument states a level sigma), the others are 6-DOF. The instrument is the campaign's
(campaign.yaml ``instrument: {model: ...}``), with the step's non-zero sigma keys overriding
its terms. The datum is free, with inner constraints over ``datum`` (all points when empty).
Outcome: pass when the global test passes and snooping leaves nothing flagged, else fail.
"""

from __future__ import annotations

from typing import Literal, Optional

import numpy as np
from pydantic import create_model

from fieldcal.core.instrument import ARCSEC, SIGMA_KEYS, InstrumentModel
from fieldcal.core.network import Datum, Options, adjust
from fieldcal.core.network.assemble import network_of, shot_covariance, station_spec
from fieldcal.core.network.results import outlier_rows, point_rows, station_rows
from fieldcal.errors import InputError
from fieldcal.procedure import risk
from fieldcal.procedure.kinds._base import Names, Num, Publish, StepModel, StepOutput, as_float
from fieldcal.procedure.uncertainty import from_point_covariances

KIND = "adjust"
REFS = {"measure": ("measure",), "levels": ("level",)}
PANEL = "points"


class _AdjustKeys(StepModel):
    kind: Literal["adjust"]
    measure: list[str]
    levels: list[str] = []
    points: Names
    datum: Names = []
    field: str
    alpha: Num = 0.05
    model: Optional[str] = None


# The keys above, then one per term of the instrument model in the key's unit (arcsec, mm, ppm:
# core.instrument.SIGMA_KEYS); a term > 0 overrides the campaign instrument's.
AdjustStep = create_model("AdjustStep", __base__=_AdjustKeys, __module__=__name__,
                          **{key: (Num, 0.0) for key in SIGMA_KEYS})


Step = AdjustStep


def points_out(step: dict) -> set:
    return set(step["points"])


def check(step: dict, c) -> None:
    c.need(step["points"], step["measure"], "points")
    if step.get("datum"):
        c.need(step["datum"], step["measure"], "datum")
    if len(step["measure"]) < 2:
        c.fail("measure", "a network adjustment needs the measure steps of at least two stations")


def fields_published(step: dict) -> list[str]:
    return [step["field"]]


def panel_title(values: dict) -> str:
    return f"adjusted network, sigma0 {values.get('sigma0', float('nan')):.3f} (mm)"


def rule(spec: dict, result: dict) -> tuple:
    return ("global chi-square test of sigma0 and Baarda w of every observation (Sidak)", None, None,
            f"passes when the global test passes at alpha {spec.get('alpha', 0.05)} and no |w| is above its "
            "critical value after data snooping")


def _instrument(ctx, step):
    name = step.get("model") or (ctx.campaign.manifest.instrument.model if ctx.campaign is not None else None)
    over = {}
    for key in SIGMA_KEYS:
        v = as_float(step.get(key))
        if v is None or v < 0:
            raise InputError(f"{key} must be a number >= 0, got {step.get(key)!r}")
        if v > 0:
            over[key] = v
    mapping = ({"model": name} if name else {}) | over
    return InstrumentModel.from_mapping(mapping, "")


def report_values(res, points) -> dict:
    """What the report's network sheet shows beside the summary (docs/report.md): the 95 %
    ellipsoid semi-axes per point, the stations' sigmas, the named outliers, and per shot still used its range (m),
    zenith angle V (deg) and residuals (Hz, V arcsec; D mm), by fieldcal.network.report's rows."""

    ell = {r["name"]: r["ellipsoid_95"] for r in point_rows(res) if r["name"] in set(points)}
    act = np.flatnonzero(res.active)
    n = len(act)
    rows = res.rows
    resid = np.asarray(rows["residual"][:3 * n], float).reshape(3, n)  # shot rows first: hz, v, d
    hvd = res.network.shots.hvd[act]
    shots = {"station": list(rows["station"][:n]), "point": list(rows["point"][:n]),
             "range_m": (hvd[:, 2] / 1000.0).tolist(), "zenith_deg": np.degrees(hvd[:, 1]).tolist(),
             "hz_arcsec": (resid[0] / ARCSEC).tolist(), "v_arcsec": (resid[1] / ARCSEC).tolist(),
             "d_mm": resid[2].tolist()}
    outliers = [{k: float(v) if isinstance(v, np.floating) else v for k, v in r.items()}
                for r in outlier_rows(res)]
    st_sigma = {r["name"]: {"sigma_position": r["sigma_position"], "shots": r["shots"]} for r in station_rows(res)}
    return {"ellipsoid_95": ell, "outliers": outliers, "shot_residuals": shots, "station_sigma": st_sigma}


def run(ctx, step) -> StepOutput:
    model = _instrument(ctx, step)
    ups = {ctx.values[s]["station"]: ctx.values[s]["up"] for s in step.get("levels") or []}
    stations, seen = [], set()
    for mid in step["measure"]:
        v = ctx.values[mid]
        st = v["station"]
        if st in seen:
            raise InputError(f"station {st} is named by two measure steps")
        seen.add(st)
        names, xyz, where = [], [], []
        for r, pts in enumerate(v["rounds"], start=1):
            for n, p in pts.items():
                names.append(n)
                xyz.append(p)
                where.append(f"{mid} round {r}")
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        cov = shot_covariance(st, names, xyz, None, model, [], "")
        stations.append((station_spec(st, ups.get(st), model), names, xyz, cov, where))
    datum = Datum("free", list(step["datum"]) if step.get("datum") else None)
    net = network_of(ctx.procedure, stations, datum)
    alpha = as_float(step.get("alpha"))
    if alpha is None or not 0 < alpha < 1:
        raise InputError(f"alpha must be between 0 and 1, got {step.get('alpha')!r}")
    res = adjust(net, Options(alpha=alpha))
    index = {n: j for j, n in enumerate(net.point_names)}
    missing = [p for p in step["points"] if p not in index]
    if missing:
        raise InputError(f"points not measured by any station: {', '.join(missing)}")
    pts = {p: res.points_xyz[index[p]].tolist() for p in step["points"]}
    cov = {p: res.points_cov[index[p]].tolist() for p in step["points"]}
    sigma = {p: np.sqrt(np.clip(np.diag(res.points_cov[index[p]]), 0, None)).tolist() for p in step["points"]}
    removed = [{k: r[k] for k in ("station", "point", "kind", "w", "estimated_error", "where")} for r in res.removed]
    ok = res.ok()
    stations_out = {s.name: {"position": res.state.c[i].tolist(), "rotation": res.state.R[i].tolist(),
                             "kind": s.kind} for i, s in enumerate(net.stations)}
    g = res.global_test
    # the global test rejects an honest network with probability alpha (two-sided chi-square);
    # the data snooping removes the shots it flags rather than failing (docs/network.md)
    g_risk = {"stated": True, "tolerance": "global chi-square test (alpha)", "auto": False, "false_fail": alpha,
              "method": "the chi-square distribution of the weighted residuals (docs/network.md)",
              "statement": risk.statement(alpha)}
    msg = (f"{len(net.stations)} stations, {len(net.point_names)} points, {3 * len(net.shots)} observations: "
           f"sigma0 {res.sigma0:.3f}, redundancy {res.dof}, global test {g['outcome']} "
           f"(alpha {alpha:g}: {g_risk['statement']})"
           + (f"; removed {len(removed)} shot(s): " + "; ".join(
               f"{r['station']} -> {r['point']}: {r['kind']} w = {r['w']:.1f}" for r in removed) if removed else "")
           + ("" if ok else f"; {int(res.flagged().sum())} observation(s) still flagged"))
    provenance = {"procedure": ctx.procedure, "recipe_sha256": ctx.recipe_sha256, "source_step": step["id"],
                  "method": "network adjustment (docs/network.md)", "datum": {"kind": "free",
                                                                              "points": res.datum_points},
                  "covariance_mm2": cov, "sigma0": res.sigma0, "dof": res.dof, "global_test": g,
                  "uncertainty": from_point_covariances(pts, cov, f"{ctx.procedure}/{step['id']}",
                                                        "the network adjustment's covariance (docs/network.md)"),
                  "instrument": model.as_dict(), "removed": removed, "stations": stations_out,
                  "inputs": {mid: {"station": ctx.values[mid]["station"],
                                   "imports": ctx.values[mid].get("imports", [])} for mid in step["measure"]}}
    values = {"points": pts, "sigma": sigma, "covariance_mm2": cov, "sigma0": res.sigma0, "dof": res.dof,
              "global_test": g, "risk": g_risk, "removed": removed, "stations": stations_out, "field": step["field"],
              "acceptance": "pass" if ok else "fail", "datum_points": res.datum_points,
              **report_values(res, step["points"])}
    return StepOutput("pass" if ok else "fail", msg, values, Publish(step["field"], pts, provenance))
