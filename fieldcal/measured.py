"""One measured point: the record an import reads and the campaign store keeps.

:class:`MeasuredPoint` is the part both agree on: which point, at which station, in which
round, its coordinates ``x, y, z`` in mm in that station's frame and their standard
uncertainty. ``fieldcal.io.observations.Observation`` adds where it was read from;
``fieldcal.store.rows.ObservationRow`` adds its ids and line in the store. This module
imports nothing from fieldcal, so the store (stdlib only) and io may both build on it
(docs/architecture.md).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class MeasuredPoint:
    """``point`` as measured at ``station`` in ``round`` (1-based).

    x, y, z : mm, in the frame of ``station``
    sigma   : (sx, sy, sz) standard uncertainty in mm per axis, or None when not stated
    """

    station: str
    point: str
    round: int
    x: float
    y: float
    z: float
    sigma: tuple[float, float, float] | None

    @property
    def xyz(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.z)
