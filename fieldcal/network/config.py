"""network.yaml: the input of ``fieldcal adjust`` (a contract: keys are kept; docs/network.md).

    network: HALL-4
    instrument: {model: leica-at500}          # or sigma_hz_arcsec, sigma_v_arcsec, ...
    stations:
      ST1:
        exports: [st1.csv]
        format: spherical                      # import options as in campaign.yaml
        angles: gon                            # gon|deg|rad, hz: ccw|cw, vertical: zenith|elevation
        units: m
        levelled: true                         # or level: {...}, or neither (6-DOF)
        instrument: {sigma_d_mm: 0.01}         # optional per-station override
        range_scale: false                     # estimate a range scale (ppm) for this station
    datum:
      free: [P01, P02, P03, P04]               # or free: all | fixed: nominals.csv
                                               # | weighted: {file: nominals.csv, sigma_mm: 0.02} | station: ST1
    distances: [scalebars.csv]                 # from,to,distance[,sigma] in mm
    variance_components: false                 # optional: estimate one factor per instrument and observable
    max_iterations: 50                         # optional: Gauss-Newton iterations before giving up
"""

from __future__ import annotations

from typing import Any, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fieldcal import yamlfile
from fieldcal.campaign.manifest import StationData
from fieldcal.errors import RecipeError


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class NetworkStation(StationData):
    angles: Optional[Literal["gon", "deg", "rad"]] = None
    hz: Optional[Literal["ccw", "cw"]] = None
    vertical: Optional[Literal["zenith", "elevation"]] = None
    instrument: Optional[dict[str, Any]] = None
    range_scale: bool = False


class NominalFile(_Strict):
    file: str
    units: Optional[Literal["mm", "m", "in"]] = None
    sigma_mm: Optional[float] = Field(default=None, gt=0)


class DatumSpec(_Strict):
    free: Optional[Union[Literal["all"], list[str]]] = None
    fixed: Optional[Union[str, NominalFile]] = None
    weighted: Optional[NominalFile] = None
    station: Optional[str] = None

    @model_validator(mode="after")
    def _one(self):
        given = [k for k in ("free", "fixed", "weighted", "station") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of free, fixed, weighted, station"
                             + (f" (got {', '.join(given)})" if given else ""))
        return self

    @property
    def kind(self) -> str:
        return next(k for k in ("free", "fixed", "weighted", "station") if getattr(self, k) is not None)


class NetworkFile(_Strict):
    network: str = Field(min_length=1)
    instrument: Optional[dict[str, Any]] = None
    stations: dict[str, NetworkStation] = Field(min_length=1)
    datum: DatumSpec = Field(default_factory=lambda: DatumSpec(free="all"))
    distances: list[str] = Field(default_factory=list)
    variance_components: bool = False
    max_iterations: int = Field(default=50, ge=1, le=1000)


def load_network_file(path: str) -> tuple[NetworkFile, dict]:
    data, lines = yamlfile.load(path)
    if not isinstance(data, dict):
        raise RecipeError("network.yaml must be a mapping (network, instrument, stations, datum)",
                          context=f"{path}:1")
    if isinstance(data.get("network"), (int, float)) and not isinstance(data.get("network"), bool):
        data = {**data, "network": str(data["network"])}
    try:
        return NetworkFile.model_validate(data), lines
    except ValidationError as exc:
        raise yamlfile.pydantic_error(exc, str(path), lines) from None


def where(path: str, lines: dict, *loc) -> str:
    line = yamlfile.line_of(lines, loc)
    return f"{path}:{line}" if line else str(path)
