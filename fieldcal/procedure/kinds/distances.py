"""``distances``: the station-to-station distance table of a multilateration, from the operator (mm)."""

from __future__ import annotations

from typing import Literal

from fieldcal.procedure.kinds._base import StationStepModel, StepOutput

KIND = "distances"
OPERATOR = True
MEASUREMENT = True


class DistancesStep(StationStepModel):
    kind: Literal["distances"]


Step = DistancesStep


def run(ctx, step) -> StepOutput:
    data = ctx.operator.distances(ctx, step)
    return StepOutput("pass", f"{len(data['records'])} distances from {data['file']}", data)
