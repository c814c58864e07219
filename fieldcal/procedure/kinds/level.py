"""``level``: gravity-up in the station frame, from the operator (tilt in arcsec reported)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from fieldcal.procedure.kinds._base import StepModel, StepOutput

KIND = "level"
OPERATOR = True


class LevelStep(StepModel):
    kind: Literal["level"]
    station: str


Step = LevelStep


def run(ctx, step) -> StepOutput:
    lv = ctx.operator.level(ctx, step)
    up = np.asarray(lv["up"], dtype=float)
    up = up / np.linalg.norm(up)
    latest = ctx.store.levels(ctx.procedure, step["station"])
    if latest is None or list(latest.up) != up.tolist() or latest.source != lv["source"]:
        ctx.store.add_level(ctx.procedure, step["station"], up.tolist(), lv["source"], actor=ctx.operator.actor)
    tilt = float(np.degrees(np.arccos(np.clip(up[2], -1, 1))) * 3600)
    return StepOutput("pass", f"level of {step['station']}: tilt {tilt:.1f} arcsec ({lv['source']})",
                      {"up": up.tolist(), "source": lv["source"], "station": step["station"]})


def linear(chain, step, values) -> dict:
    """The level reading to first order: two tilt errors of sigma_level (docs/uncertainty.md)."""
    from fieldcal.core import chains as ch

    station = step["station"]
    return {"up": ch.level(chain.model(station), values["up"], f"{chain.ctx.procedure}/{station}/level")}
