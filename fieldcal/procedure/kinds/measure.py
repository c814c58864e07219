"""``measure``: rounds of points in the station frame, from the operator (mm)."""

from __future__ import annotations

from typing import Literal, Union

from fieldcal.core import chains as ch
from fieldcal.procedure.kinds._base import Names, StationStepModel, StepOutput

KIND = "measure"
OPERATOR = True
MEASUREMENT = True


class MeasureStep(StationStepModel):
    kind: Literal["measure"]
    points: Names
    rounds: Union[int, str] = "$rounds"


Step = MeasureStep


def points_out(step: dict) -> set:
    return set(step["points"])


def check(step: dict, c) -> None:
    sees = set(c.sees(step["station"]))  # a set: linear in the points
    unseen = [p for p in step["points"] if sees and p not in sees]
    if unseen:
        c.fail("points", f"station {step['station']} is not said to see {', '.join(unseen)} (its sees: list)")


def run(ctx, step) -> StepOutput:
    rounds = int(step["rounds"])
    data = ctx.operator.measurements(ctx, step, list(step["points"]), rounds)
    return StepOutput(
        "pass",
        f"{len(step['points'])} points x {len(data['rounds'])} rounds from station {step['station']}",
        {"station": step["station"], "rounds": data["rounds"], "imports": data.get("imports", [])},
    )


def linear(chain, step, values) -> dict:
    """The rounds to first order: every shot its own source (docs/uncertainty.md)."""

    station = step["station"]
    model = chain.model(station)
    rounds = values["rounds"]
    names = sorted(set.intersection(*(set(r) for r in rounds))) if rounds else []
    return {"rounds": ch.measured_rounds(model, rounds, names, f"{chain.ctx.procedure}/{station}/{step['id']}")}
