"""``publish``: a field in the campaign store, from an average (or selfcal) step's points.

The field is part of the step's output (:class:`Publish`); the engine stores it with the
step's values and publishes it, also when the step is reused on a rerun.
"""

from __future__ import annotations

from typing import Literal

from fieldcal.procedure.kinds._base import Publish, StepModel, StepOutput
from fieldcal.procedure.uncertainty import published_uncertainty, words

KIND = "publish"
REFS = {"source": ("average", "selfcal")}
PANEL = "points"
# what a published field's provenance keeps of each earlier step's values
_PROVENANCE_KEYS = ("station", "imports", "up", "source", "origin", "baseline_mm", "kind", "field", "excluded",
                    "deviation")


class PublishStep(StepModel):
    kind: Literal["publish"]
    field: str
    source: str


Step = PublishStep


def fields_published(step: dict) -> list[str]:
    return [step["field"]]


def panel_title(values: dict) -> str:
    return f"published field {values['field']!r} (mm)"


def run(ctx, step) -> StepOutput:
    src = ctx.values[step["source"]]
    inputs = {}
    for sid, v in ctx.values.items():
        keep = {k: v[k] for k in _PROVENANCE_KEYS if k in v}
        if keep:
            inputs[sid] = keep
    src_outcome = src.get("acceptance", "pass")

    unc = published_uncertainty(ctx, step["source"])
    publish = Publish(step["field"], src["points"], {
        "inputs": inputs, "source_outcome": src_outcome,
        "procedure": ctx.procedure, "recipe_sha256": ctx.recipe_sha256, "source_step": step["source"],
        "rounds": src.get("n_rounds"), "max_dev": src.get("max_dev"),
        "method_steps": {k: v.get("fits") for k, v in ctx.values.items() if "fits" in v},
        "uncertainty": unc,
        **src.get("provenance_extra", {}),
    })
    said = words(unc)
    if src_outcome in ("fail", "error"):
        return StepOutput("fail", f"published field {step['field']!r} ({len(src['points'])} points) although "
                          f"{step['source']} failed its acceptance: later steps use it, the campaign fails; {said}",
                          {"field": step["field"], "points": src["points"], "source_outcome": src_outcome}, publish)
    return StepOutput("pass", f"published field {step['field']!r} ({len(src['points'])} points); {said}",
                      {"field": step["field"], "points": src["points"]}, publish)
