"""``locate``: T_assembly_from_station per round, a best fit of measured points on a field."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fieldcal.core import chains as ch
from fieldcal.core.bestfit import fit
from fieldcal.core.containment import check as containment_check
from fieldcal.core.tolerance import Tolerance
from fieldcal.errors import InputError
from fieldcal.procedure import risk
from fieldcal.procedure import uncertainty as uq
from fieldcal.procedure.kinds import _base as kb
from fieldcal.procedure.uncertainty import field_linear

KIND = "locate"
AUTO_KEYS = kb.FIT_AUTO_KEYS
REFS = {"measure": ("measure",), "level": ("level",)}
EXCLUDE = "points"
PANEL = "fits"


class LocateStep(kb.FitStepModel):
    kind: Literal["locate"]
    measure: str
    field: str
    points: kb.Names
    targets: kb.Names = Field(default_factory=list)
    level: str | None = None


Step = LocateStep


def check(step: dict, c) -> None:
    c.need(step["points"], [step["measure"]], "points")
    c.need(step["targets"], [step["measure"]], "targets")


def fields_read(step: dict) -> list[str]:
    return [step["field"]]


def fields_required(step: dict) -> list[tuple[str, str]]:
    return [("field", step["field"])]


rule = kb.fit_rule


def run(ctx, step) -> kb.StepOutput:
    nominal = ctx.field(step["field"])
    names = list(step["points"])
    missing = [n for n in names if n not in nominal]
    if missing:
        raise InputError(f"field {step['field']!r} has no {', '.join(missing)}")
    excl = kb.excluded(step, names)
    rms_tol, max_tol, tol_risk = risk.fit_tolerance(
        ctx, step, risk.locate_errors(ctx, step, names, kb.dof_of(step), excl), names, excl, kb.tol_mm)
    tol = Tolerance(rms_tol, max_tol)
    up = ctx.values[step["level"]]["up"] if step.get("level") else None
    transforms, fits, outcomes, outside, ill = [], [], [], {}, None
    nominal_xyz = kb.xyz(nominal, names)
    hull = [i for i, n in enumerate(names) if n not in excl]
    for k, r in enumerate(kb.rounds_of(ctx, step["measure"]), start=1):
        res = fit(names, kb.xyz(r, names), nominal_xyz, up=up, tolerance=tol, exclude=excl, free=kb.dof_of(step))
        transforms.append(res.transform.to_dict())
        fits.append(kb.fit_summary(res, k))
        outcomes.append(res.outcome)
        targets = list(step["targets"])
        ill = kb.ill_conditioned(res, nominal_xyz, targets, kb.xyz(r, targets) if targets else [], tol, ill)
        if targets:
            for c in containment_check([names[i] for i in hull], nominal_xyz[hull], targets,
                                       res.transform.apply(kb.xyz(r, targets))):
                if not c.inside:
                    outside[c.point] = max(outside.get(c.point, 0.0), c.outside_mm)

    level_check = None
    if not step.get("level"):  # a level the fit did not use is checked against the field's vertical
        station = ctx.values[step["measure"]]["station"]
        level_check = uq.level_check(ctx, station, step["measure"], step["field"], names, kb.dof_of(step), excl)
    pose_cov = uq.pose_covariances(ctx, step, names, kb.dof_of(step), excl)
    outcome = kb.worst(*outcomes, *(["warn"] if outside or ill else []),
                       *([level_check["outcome"]] if level_check else []))
    msg = f"located on {step['field']} ({', '.join(names)}): RMS max {max(f['rms'] for f in fits):.4f} mm, " \
          f"max |e| {max(f['max'] for f in fits):.4f} mm over {len(fits)} round(s); {tol.rule()}; " \
          f"{risk.words(tol_risk)}"
    if ill:
        msg += f"; {ill.text()}"
    if outside:
        msg += "; containment warning (Abbe): outside the hull of the fit points: " + ", ".join(
            f"{p} by {d:.0f} mm" for p, d in outside.items())
    if excl:
        msg += f"; excluded: {', '.join(excl)}"
    if level_check:
        msg += "; " + uq.level_words(level_check)
    return kb.StepOutput(outcome, msg, {"transforms": transforms, "fits": fits, "containment_outside_mm": outside,
                                        "risk": tol_risk, "rms_tol": tol.rms_mm, "max_tol": tol.max_mm,
                                        "pose_covariance": pose_cov,
                                        **({"level_check": level_check} if level_check else {}),
                                        "field": step["field"],
                                        "field_provenance": uq.provenance_copy(ctx.field_provenance(step["field"])),
                                        **({"excluded": excl} if excl else {})})


def linear(chain, step, values) -> dict:
    """Per round, points carried by the best fit on the field to first order (docs/uncertainty.md)."""

    nominal = field_linear(chain.ctx, step["field"])
    names = list(step["points"])
    excl = list(values.get("excluded") or ())
    up = chain.step(step["level"])["up"] if step.get("level") else None
    rounds = chain.rounds(step["measure"])

    def apply(k, points):
        pts, _ = ch.fitted_points([rounds[k][n] for n in names], [nominal[n] for n in names], points, names,
                                  up=up, free=kb.dof_of(step), exclude=excl)
        return pts

    return {"apply": apply, "n": len(rounds)}
