"""Step kinds, registered in one place. Each declares what it needs and computes its values.

A step function takes the step context and the resolved step (a dict) and returns a
:class:`StepOutput`. Values are plain JSON (lists, dicts, floats) so that a finished step can
be stored and reused on a rerun exactly. Coordinates: mm; per-round data are lists of
``{point: [x, y, z]}`` in the frame named by the step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from fieldcal.core.bestfit import fit
from fieldcal.core.containment import check as containment_check
from fieldcal.core.frames import frame_from_level_and_points
from fieldcal.core.tolerance import WARN_FRACTION, Tolerance
from fieldcal.core.transforms import Transform
from fieldcal.errors import InputError

OUTCOME_ORDER = {"pass": 0, "warn": 1, "fail": 2, "error": 3}


def worst(*outcomes: str) -> str:
    return max(outcomes, key=lambda o: OUTCOME_ORDER[o]) if outcomes else "pass"


@dataclass(frozen=True)
class StepOutput:
    outcome: str
    message: str
    values: dict = field(default_factory=dict)


@dataclass(frozen=True)
class StepKind:
    name: str
    needs: tuple[str, ...]        # what it needs: 'operator', step keys, 'field'
    produces: str                 # what it produces, in words
    fn: Callable


REGISTRY: dict[str, StepKind] = {}


def step_kind(name: str, needs: tuple[str, ...], produces: str):
    def deco(fn):
        REGISTRY[name] = StepKind(name, needs, produces, fn)
        return fn

    return deco


# ----------------------------------------------------------------------------- helpers

def rounds_of(ctx, refs) -> list[dict]:
    """Per-round points merged from one or more earlier steps (all with the same rounds)."""
    refs = refs if isinstance(refs, list) else [refs]
    lists = [ctx.values[r]["rounds"] for r in refs]
    n = {len(x) for x in lists}
    if len(n) != 1:
        raise InputError(f"steps {', '.join(refs)} have different numbers of rounds ({sorted(n)})")
    merged = []
    for per_round in zip(*lists):
        m: dict = {}
        for d in per_round:
            m.update(d)
        merged.append(m)
    return merged


def _xyz(points: dict, names) -> np.ndarray:
    return np.array([points[n] for n in names], dtype=float)


def _fit_summary(r, round_no: int) -> dict:
    return {
        "round": round_no,
        "rms": r.rms,
        "max": r.max_abs,
        "dof": r.dof,
        "n_points": r.n_points,
        "free": list(r.free),
        "outcome": r.outcome,
        "rule": r.tolerance.rule(),
        "residuals": {row["point"]: [row["dx"], row["dy"], row["dz"]] for row in r.residual_table()},
        "transform": r.transform.to_dict(),
    }


def _tol(value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"expected a tolerance in mm, got {value!r}") from None
    if not v > 0:
        raise InputError(f"a tolerance must be positive, got {v}")
    return v


def _dof(step: dict, up=None) -> tuple[str, ...]:
    """The free parameters a recipe states for a fit (a level fixes rx, ry in the fit itself)."""
    return tuple(step.get("dof") or ("tx", "ty", "tz", "rx", "ry", "rz"))


def _excluded(step: dict, names) -> list[str]:
    """Fit points a decision excluded (``exclude`` in the step, set by the engine); [] when none."""
    return [n for n in step.get("exclude") or () if n in names]


# ----------------------------------------------------------------------------- kinds

@step_kind("station", needs=("operator",), produces="the station set up (operator confirmation)")
def station_step(ctx, step) -> StepOutput:
    info = ctx.operator.station(ctx, step) or {}
    return StepOutput("pass", f"station {step['station']} set up", {"station": step["station"], **info})


@step_kind("level", needs=("operator",), produces="gravity-up in the station frame")
def level_step(ctx, step) -> StepOutput:
    lv = ctx.operator.level(ctx, step)
    up = np.asarray(lv["up"], dtype=float)
    up = up / np.linalg.norm(up)
    latest = ctx.store.levels(ctx.procedure, step["station"])
    if latest is None or list(latest.up) != up.tolist() or latest.source != lv["source"]:
        ctx.store.add_level(ctx.procedure, step["station"], up.tolist(), lv["source"], actor=ctx.operator.actor)
    tilt = float(np.degrees(np.arccos(np.clip(up[2], -1, 1))) * 3600)
    return StepOutput("pass", f"level of {step['station']}: tilt {tilt:.1f} arcsec ({lv['source']})",
                      {"up": up.tolist(), "source": lv["source"], "station": step["station"]})


@step_kind("measure", needs=("operator",), produces="rounds of points in the station frame")
def measure_step(ctx, step) -> StepOutput:
    rounds = int(step["rounds"])
    data = ctx.operator.measurements(ctx, step, list(step["points"]), rounds)
    return StepOutput(
        "pass",
        f"{len(step['points'])} points x {len(data['rounds'])} rounds from station {step['station']}",
        {"station": step["station"], "rounds": data["rounds"], "imports": data.get("imports", [])},
    )


@step_kind("check", needs=("measure",), produces="repeatability of rounds in the station frame")
def check_step(ctx, step) -> StepOutput:
    tol = _tol(step["tol"])
    rounds = rounds_of(ctx, step["measure"])
    names = sorted(set.intersection(*(set(r) for r in rounds)))
    arr = np.stack([_xyz(r, names) for r in rounds])
    dev = np.abs(arr - arr.mean(axis=0)).max(axis=0)
    worst_dev = float(dev.max()) if dev.size else 0.0
    outcome = "fail" if worst_dev > tol else "warn" if worst_dev > WARN_FRACTION * tol else "pass"
    return StepOutput(outcome, f"round repeatability {worst_dev:.4f} mm (tolerance {tol:g} mm)",
                      {"max_dev": dict(zip(names, dev.tolist())), "tol": tol})


@step_kind("frame", needs=("level", "measure"), produces="T_assembly_from_station per round")
def frame_step(ctx, step) -> StepOutput:
    up = ctx.values[step["level"]]["up"]
    tb1, tb2 = step["direction_points"]
    origin = [float(v) for v in step["origin"]]
    transforms, baselines = [], []
    for r in rounds_of(ctx, step["measure"]):
        fr = frame_from_level_and_points(up, r[tb1], r[tb2], origin)
        transforms.append(fr.transform.to_dict())
        baselines.append(fr.baseline_mm)
    return StepOutput(
        "pass",
        f"frame from level + {tb1}/{tb2}: baseline {np.mean(baselines):.1f} mm, M = {origin}",
        {"transforms": transforms, "baseline_mm": baselines, "origin": origin, "kind": "level+two-points"},
    )


@step_kind("locate", needs=("measure", "field"), produces="T_assembly_from_station per round (best fit)")
def locate_step(ctx, step) -> StepOutput:
    nominal = ctx.field(step["field"])
    names = list(step["points"])
    missing = [n for n in names if n not in nominal]
    if missing:
        raise InputError(f"field {step['field']!r} has no {', '.join(missing)}")
    tol = Tolerance(_tol(step["rms_tol"]), _tol(step["max_tol"]))
    up = ctx.values[step["level"]]["up"] if step.get("level") else None
    transforms, fits, outcomes, outside = [], [], [], {}
    nominal_xyz = _xyz(nominal, names)
    excl = _excluded(step, names)
    hull = [i for i, n in enumerate(names) if n not in excl]
    for k, r in enumerate(rounds_of(ctx, step["measure"]), start=1):
        res = fit(names, _xyz(r, names), nominal_xyz, up=up, tolerance=tol, exclude=excl, free=_dof(step, up))
        transforms.append(res.transform.to_dict())
        fits.append(_fit_summary(res, k))
        outcomes.append(res.outcome)
        targets = list(step["targets"])
        if targets:
            for c in containment_check([names[i] for i in hull], nominal_xyz[hull], targets,
                                       res.transform.apply(_xyz(r, targets))):
                if not c.inside:
                    outside[c.point] = max(outside.get(c.point, 0.0), c.outside_mm)
    outcome = worst(*outcomes, *(["warn"] if outside else []))
    msg = f"located on {step['field']} ({', '.join(names)}): RMS max {max(f['rms'] for f in fits):.4f} mm, " \
          f"max |e| {max(f['max'] for f in fits):.4f} mm over {len(fits)} round(s); {tol.rule()}"
    if outside:
        msg += "; containment warning (Abbe): outside the hull of the fit points: " + ", ".join(
            f"{p} by {d:.0f} mm" for p, d in outside.items())
    if excl:
        msg += f"; excluded: {', '.join(excl)}"
    return StepOutput(outcome, msg, {"transforms": transforms, "fits": fits, "containment_outside_mm": outside,
                                     "field": step["field"], "field_provenance": ctx.field_provenance(step["field"]),
                                     **({"excluded": excl} if excl else {})})


@step_kind("transfer", needs=("measure", "measure"), produces="carried points in the target station frame")
def transfer_step(ctx, step) -> StepOutput:
    src = rounds_of(ctx, step["source"])
    dst = rounds_of(ctx, step["target"])
    if len(src) != len(dst):
        raise InputError(f"{step['source']} has {len(src)} rounds but {step['target']} has {len(dst)}")
    common, carry = list(step["common"]), list(step["carry"])
    tol = Tolerance(_tol(step["rms_tol"]), _tol(step["max_tol"]))
    out_rounds, fits, outcomes = [], [], []
    excl = _excluded(step, common)
    for k, (a, b) in enumerate(zip(src, dst), start=1):
        res = fit(common, _xyz(a, common), _xyz(b, common), tolerance=tol, exclude=excl, free=_dof(step))
        fits.append(_fit_summary(res, k))
        outcomes.append(res.outcome)
        out_rounds.append(dict(zip(carry, res.transform.apply(_xyz(a, carry)).tolist())))
    return StepOutput(
        worst(*outcomes),
        f"{step['source']} located in {step['target']} on {', '.join(common)}: RMS max "
        f"{max(f['rms'] for f in fits):.4f} mm; carried {', '.join(carry)}; {tol.rule()}"
        + (f"; excluded: {', '.join(excl)}" if excl else ""),
        {"rounds": out_rounds, "fits": fits, **({"excluded": excl} if excl else {})},
    )


@step_kind("average", needs=("measure", "transforms"), produces="mean of rounds in the assembly frame")
def average_step(ctx, step) -> StepOutput:
    tol = _tol(step["round_tol"])
    names = list(step["points"])
    transforms = [Transform.from_dict(d) for d in ctx.values[step["transforms"]]["transforms"]]
    rounds = rounds_of(ctx, step["measure"])
    if len(transforms) != len(rounds):
        raise InputError(f"{len(transforms)} transforms for {len(rounds)} rounds")
    arr = np.stack([T.apply(_xyz(r, names)) for T, r in zip(transforms, rounds)])
    mean = arr.mean(axis=0)
    dev = np.abs(arr - mean).max(axis=0)
    worst_dev = float(dev.max())
    outcome = "fail" if worst_dev > tol else "warn" if worst_dev > WARN_FRACTION * tol else "pass"
    worst_round = np.abs(arr - mean).argmax(axis=0) + 1  # (points, 3): the round furthest from the mean
    bad = [f"{n} {'xyz'[a]} (round {worst_round[i, a]})" for i, n in enumerate(names) for a in range(3)
           if dev[i, a] > tol]
    msg = f"{len(names)} points, mean of {len(rounds)} rounds; max |deviation from mean| {worst_dev:.4f} mm " \
          f"(tolerance {tol:g} mm per axis)" + (f"; over tolerance: {', '.join(bad)}" if bad else "")
    return StepOutput(outcome, msg, {
        "points": dict(zip(names, mean.tolist())),
        "max_dev": dict(zip(names, dev.tolist())),
        "rounds": [dict(zip(names, a.tolist())) for a in arr],
        "round_tol": tol,
        "n_rounds": len(rounds),
        "acceptance": outcome,
    })


@step_kind("publish", needs=("average",), produces="a published field in the campaign store")
def publish_step(ctx, step) -> StepOutput:
    src = ctx.values[step["source"]]
    inputs = {}
    for sid, v in ctx.values.items():
        keep = {k: v[k] for k in ("station", "imports", "up", "source", "origin", "baseline_mm", "kind", "field",
                                  "excluded", "deviation") if k in v}
        if keep:
            inputs[sid] = keep
    src_outcome = src.get("acceptance", "pass")
    ctx.pending_publish = (step["field"], src["points"], {
        "inputs": inputs, "source_outcome": src_outcome,
        "procedure": ctx.procedure, "recipe_sha256": ctx.recipe_sha256, "source_step": step["source"],
        "rounds": src.get("n_rounds"), "max_dev": src.get("max_dev"),
        "method_steps": {k: v.get("fits") for k, v in ctx.values.items() if "fits" in v},
        **src.get("provenance_extra", {}),
    })
    if src_outcome in ("fail", "error"):
        return StepOutput("fail", f"published field {step['field']!r} ({len(src['points'])} points) although "
                          f"{step['source']} failed its acceptance: later steps use it, the campaign fails",
                          {"field": step["field"], "points": src["points"], "source_outcome": src_outcome})
    return StepOutput("pass", f"published field {step['field']!r} ({len(src['points'])} points)",
                      {"field": step["field"], "points": src["points"]})


from fieldcal.procedure import consistency as _consistency  # noqa: E402,F401  (registers 'consistency')
from fieldcal.procedure import selfcal_step as _selfcal  # noqa: E402,F401  (registers 'distances', 'selfcal')
