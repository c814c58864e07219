"""``station``: the operator sets a station up (an operator confirmation)."""

from __future__ import annotations

from typing import Literal

from fieldcal.procedure.kinds._base import StationStepModel, StepOutput

KIND = "station"
OPERATOR = True


class StationStep(StationStepModel):
    kind: Literal["station"]


Step = StationStep


def run(ctx, step) -> StepOutput:
    info = ctx.operator.station(ctx, step) or {}
    return StepOutput("pass", f"station {step['station']} set up", {"station": step["station"], **info})
