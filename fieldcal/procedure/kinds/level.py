"""``level``: gravity-up in the station frame, from the operator (tilt in arcsec reported)."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from fieldcal.core import chains as ch
from fieldcal.core.frames import up_from_tilts
from fieldcal.procedure.kinds._base import StationStepModel, StepOutput

KIND = "level"
OPERATOR = True

# A level reading, wherever it is typed (campaign.yaml ``level:``, the guide's prompt): the units
# of a tilt, rad per unit, and the slope electronic levels show (mm/m: angle = atan(slope)).
ANGLE_UNITS = {"rad": 1.0, "mrad": 1e-3, "urad": 1e-6, "deg": math.pi / 180.0,
               "arcsec": math.pi / 648000.0, "gon": math.pi / 200.0}
TILT_UNITS = tuple(ANGLE_UNITS) + ("mm/m",)
# A tilt beyond this is refused (docs/operator.md, Tilt signs): larger than the working range of
# trackers' built-in levels and of precision electronic levels; such a station is relevelled.
COMPENSATOR_RANGE_RAD = 3e-3
TILT_SIGNS = ("tilt_x and tilt_y are right-hand rotations of the station about its own x and y axes: "
              "positive tilt_x raises the +Y side (z tips to -Y), positive tilt_y lowers the +X side "
              "(z tips to +X)")
LEVELLED = "levelled station (tilt 0)"


def tilt_rad(value: float, unit: str | None, label: str = "tilt") -> float:
    """One tilt reading in rad, from its value and unit (never assumed: None is refused), checked
    against the compensator range. Raises ValueError with a one-line message."""
    if unit is None:
        raise ValueError(f"{label} {value:g} has no unit: state it (one of {', '.join(TILT_UNITS)}); "
                         "a tilt's unit is never assumed")
    if unit not in TILT_UNITS:
        raise ValueError(f"unknown tilt unit {unit!r}: use one of {', '.join(TILT_UNITS)}")
    if not math.isfinite(value):
        raise ValueError(f"{label} {value!r} is not a finite number")
    rad = math.atan(value * 1e-3) if unit == "mm/m" else value * ANGLE_UNITS[unit]
    if abs(rad) > COMPENSATOR_RANGE_RAD:
        lim = COMPENSATOR_RANGE_RAD
        raise ValueError(f"{label} = {value:g} {unit} ({rad * 1e3:.3g} mrad) is not a plausible level reading: "
                         f"beyond the compensator range of {lim * 1e3:g} mrad ({math.degrees(lim) * 3600:.0f} "
                         "arcsec); check the unit, or relevel the tracker")
    return rad


class LevelStep(StationStepModel):
    kind: Literal["level"]


Step = LevelStep


def up_from_reading(tilt_x: float, tilt_y: float, unit: str) -> tuple[list[float], str]:
    """(up, source) from two tilt readings in ``unit`` (signs: TILT_SIGNS, docs/methods.md §2).
    Raises ValueError (one line) for a missing or unknown unit or a tilt beyond the compensator."""
    rx, ry = tilt_rad(tilt_x, unit, "tilt_x"), tilt_rad(tilt_y, unit, "tilt_y")
    return up_from_tilts(rx, ry).tolist(), f"tilts x {tilt_x:g} y {tilt_y:g} {unit}"


def level_of(station) -> tuple[list[float], str] | None:
    """(up, source) from a station's level entry (campaign.yaml ``levelled:`` or ``level:``),
    None when it gives none."""
    if station.levelled:
        return [0.0, 0.0, 1.0], LEVELLED
    lv = station.level
    if lv is None:
        return None
    if lv.up is not None:
        return list(lv.up), "up vector"
    return up_from_reading(lv.tilt_x, lv.tilt_y, lv.unit)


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

    station = step["station"]
    return {"up": ch.level(chain.model(station), values["up"], f"{chain.ctx.procedure}/{station}/level")}
