"""What every step kind module shares: the step's base schema, its output and small helpers.

A kind's function takes the step context and the resolved step (a dict) and returns a
:class:`StepOutput`. Values are plain JSON (lists, dicts, floats) so that a finished step can
be stored and reused on a rerun exactly. Coordinates: mm; per-round data are lists of
``{point: [x, y, z]}`` in the frame named by the step. See docs/step-kinds.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from fieldcal.core.conditioning import of_fit
from fieldcal.core.tolerance import WARN_FRACTION, worst  # noqa: F401  (re-exported for kind modules)
from fieldcal.errors import InputError

Num = Union[float, str]          # a number or "$param"
Names = Union[list[str], str]     # a list of point names (items may be "$param") or "$param"
ALL_DOF = ("tx", "ty", "tz", "rx", "ry", "rz")

class Strict(BaseModel):
    # defer_build: the validators are built when pydantic first judges a recipe; a plainly
    # valid one is checked by fieldcal.plainvalid (docs/startup-and-import.md)
    model_config = ConfigDict(extra="forbid", frozen=True, defer_build=True)


class StepModel(Strict):
    """The keys every step has; a kind's model adds ``kind: Literal[...]`` and its own keys."""

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9-]*$")
    title: str
    instruction: str = ""


class StationStepModel(StepModel):
    """A step done at one station (station, level, measure, distances): ``station`` names one
    of the recipe's stations (checked when the recipe loads)."""

    station: str


class FitStepModel(StepModel):
    """The keys of a best-fit step (locate, transfer; consistency's inner fits): the degrees of
    freedom the fit may use and its tolerances on RMS and max |residual| (mm, or auto)."""

    dof: Names = Field(default_factory=lambda: list(ALL_DOF))
    rms_tol: Num
    max_tol: Num


FIT_AUTO_KEYS = ("rms_tol", "max_tol")  # a fit step's tolerances may be auto (docs/uncertainty.md)


@dataclass(frozen=True)
class Publish:
    """A field a step publishes to the campaign store: name, {point: [x, y, z]} mm, provenance."""

    field: str
    points: dict
    provenance: dict

    def to_json(self) -> dict:
        return {"field": self.field, "points": self.points, "provenance": self.provenance}

    @classmethod
    def from_json(cls, d: dict) -> Publish:
        return cls(d["field"], d["points"], d["provenance"])


@dataclass(frozen=True)
class StepOutput:
    outcome: str
    message: str
    values: dict = field(default_factory=dict)
    publish: Publish | None = None   # stored with the values (key PUBLISH_KEY), published by the engine


PUBLISH_KEY = "publish"


# ----------------------------------------------------------------------------- helpers

def rounds_of(ctx, refs) -> list[dict]:
    """Per-round points merged from one or more earlier steps (all with the same rounds)."""
    refs = refs if isinstance(refs, list) else [refs]
    lists = [ctx.values[r]["rounds"] for r in refs]
    n = {len(x) for x in lists}
    if len(n) != 1:
        raise InputError(f"steps {', '.join(refs)} have different numbers of rounds ({sorted(n)})")
    return merge_rounds(lists)


def merge_rounds(lists) -> list[dict]:
    """Round k of the result holds the points of round k of every list ({point: value} each)."""
    merged = []
    for per_round in zip(*lists):
        m: dict = {}
        for d in per_round:
            m.update(d)
        merged.append(m)
    return merged


def xyz(points: dict, names) -> np.ndarray:
    return np.array([points[n] for n in names], dtype=float)


def fit_summary(r, round_no: int) -> dict:
    return {
        "round": round_no,
        "rms": r.rms,
        "max": r.max_abs,
        "dof": r.dof,
        "n_points": r.n_points,
        "free": list(r.free),
        "outcome": r.outcome,
        "rule": r.tolerance.rule(),
        "residuals": dict(zip(r.names, r.residuals.tolist())),  # (residual_table's numbers, no row dicts)
        "transform": r.transform.to_dict(),
    }


def ill_conditioned(res, nominal_xyz, targets, targets_station_xyz, tol, worst_so_far):
    """The worse of ``worst_so_far`` and this fit's conditioning when its geometry leaves the
    targets ill-determined (fieldcal.core.conditioning, docs/operator.md), else ``worst_so_far``."""

    c = of_fit(res, nominal_xyz, targets, targets_station_xyz)
    if not c.warns(tol.max_mm):
        return worst_so_far
    return c if worst_so_far is None or c.predicted_mm > worst_so_far.predicted_mm else worst_so_far


def tol_mm(value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"expected a tolerance in mm, got {value!r}",
                         hint="or auto [P %]: the limit from the instrument model (docs/uncertainty.md)") from None
    if not v > 0:
        raise InputError(f"a tolerance must be positive, got {v}")
    return v


def dof_of(step: dict) -> tuple[str, ...]:
    """The free parameters a recipe states for a fit (a level fixes rx, ry in the fit itself)."""
    return tuple(step.get("dof") or ALL_DOF)


def excluded(step: dict, names) -> list[str]:
    """Fit points a decision excluded (``exclude`` in the step, set by the engine); [] when none."""
    return [n for n in step.get("exclude") or () if n in names]


def as_float(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def g(v) -> str:
    f = as_float(v)
    return f"{f:g}" if f is not None else "?"


def round_tol_rule(what: str, spec: dict, result: dict) -> tuple:
    """The report's rule of a step judged on one round tolerance (``round_tol`` or ``tol``, mm)."""
    tol = result.get("round_tol", result.get("tol", spec.get("round_tol", spec.get("tol"))))
    return what, as_float(tol), None, (f"<= {g(tol)} mm passes; over {WARN_FRACTION:g} x {g(tol)} mm warns; "
                                       f"over {g(tol)} mm fails")


def fit_rule(spec: dict, result: dict) -> tuple:
    """The report's rule of a best-fit step (rms_tol / max_tol, mm)."""
    fits = result.get("fits") or []
    return ("best-fit RMS and max |residual| of the fit points, each round",
            as_float(result.get("rms_tol", spec.get("rms_tol"))), as_float(result.get("max_tol", spec.get("max_tol"))),
            fits[0]["rule"] if fits else "")
