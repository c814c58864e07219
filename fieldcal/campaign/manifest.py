"""campaign.yaml: the user-facing manifest of a campaign (a contract: keys are kept).

    campaign: HULL-3
    site: Hull block 3, bay 2
    operator: {id: jqi, name: Jane Q. Inspector}
    instrument: {model: Leica AT901, serial: "392108"}   # + a shipped model or sigma_* keys
                                                          # (docs/uncertainty.md)
    procedures:
      - run: external-field
        parameters: {origin: [3000, 0, 5000], rounds: 3}
        stations:
          OUT:
            levelled: true            # or level: {up: [ux, uy, uz]}
                                      # or level: {tilt_x: 0.012, tilt_y: -0.004, unit: mrad}
            exports: [exports/out-r1.txt, exports/out-r2.txt, exports/out-r3.txt]
            format: sa
            rename: {"Point 1": ERS1}
    allow_outside: false              # true: exports may lie outside the campaign folder
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

from fieldcal import plainvalid, yamlfile
from fieldcal.campaign.folder import MANIFEST, STORE, read_manifest
from fieldcal.procedure.kinds.level import tilt_rad
from fieldcal.procedure.uncertainty import instrument_model


class _Strict(BaseModel):
    # defer_build: the validators are built when pydantic first judges a manifest; a plainly
    # valid one is checked by fieldcal.plainvalid (docs/startup-and-import.md)
    model_config = ConfigDict(extra="forbid", frozen=True, defer_build=True)


def _text(v):
    """YAML reads an unquoted serial number such as 392108 as an int: keep it as text."""
    if isinstance(v, bool):
        return v
    return str(v) if isinstance(v, (int, float)) else v


Text = Annotated[str, BeforeValidator(_text)]


class Person(_Strict):
    id: Text
    name: Text


class _InstrumentModel(_Strict):
    """The uncertainty model of a tracker (docs/uncertainty.md): ``model`` a shipped model
    name, or the sigma_* keys (standard uncertainties, k = 1)."""

    sigma_hz_arcsec: Optional[float] = None
    sigma_v_arcsec: Optional[float] = None
    sigma_transverse_mm: Optional[float] = None
    sigma_d_mm: Optional[float] = None
    sigma_d_ppm: Optional[float] = None
    sigma_level_arcsec: Optional[float] = None

    def mapping(self) -> dict:
        return {k: v for k, v in plainvalid.dump(self).items() if v is not None}


class Instrument(_InstrumentModel):
    """The campaign's tracker: model and serial, and its uncertainty model."""

    model: Text
    serial: Text


class StationInstrument(_InstrumentModel):
    """A station's own instrument (overrides the campaign's): any of the same keys."""

    model: Optional[Text] = None
    serial: Optional[Text] = None


class Level(_Strict):
    """One of: up (gravity-up in the station frame), or two tilt readings with their unit."""

    up: Optional[list[float]] = Field(default=None, min_length=3, max_length=3)
    tilt_x: Optional[float] = None
    tilt_y: Optional[float] = None
    unit: Optional[Literal["rad", "mrad", "urad", "deg", "arcsec", "gon", "mm/m"]] = None

    @model_validator(mode="after")
    def _one_form(self):
        tilts = self.tilt_x is not None or self.tilt_y is not None
        if self.up is not None:
            n = math.sqrt(sum(u * u for u in self.up))
            if not all(math.isfinite(u) for u in self.up) or n < 1e-9:
                raise ValueError("up must be a finite non-zero vector [ux, uy, uz]")
            tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, self.up[2] / n))))
            if tilt_deg > 10:
                raise ValueError(f"up is {tilt_deg:.1f} deg from the station z axis: not a level reading "
                                 "(a tracker's level is within a few degrees of its z axis)")
        if tilts:
            for label, t in (("tilt_x", self.tilt_x), ("tilt_y", self.tilt_y)):
                if t is not None:
                    tilt_rad(t, self.unit, label)
        if self.up is not None and tilts:
            raise ValueError("give either up or tilt_x/tilt_y, not both")
        if self.up is None and not (self.tilt_x is not None and self.tilt_y is not None):
            raise ValueError("give up: [ux, uy, uz] or both tilt_x and tilt_y")
        return self


class StationData(_Strict):
    levelled: Optional[bool] = None
    level: Optional[Level] = None
    exports: list[str] = Field(default_factory=list)
    format: Optional[str] = None
    units: Optional[Literal["mm", "m", "in"]] = None
    profile: Optional[str] = None
    sheet: Optional[str] = None
    rename: dict[str, str] = Field(default_factory=dict)
    distances: Optional[str] = None  # for station self-calibration: a from,to,distance table
    instrument: Optional[StationInstrument] = None  # this station's tracker, if not the campaign's

    @model_validator(mode="after")
    def _level_forms(self):
        if self.levelled and self.level is not None:
            raise ValueError("give either levelled: true or level: {...}, not both")
        return self


class ProcedureEntry(_Strict):
    run: str
    parameters: dict[str, Any] = Field(default_factory=dict)
    stations: dict[str, StationData] = Field(default_factory=dict)


class Manifest(_Strict):
    campaign: Annotated[str, BeforeValidator(_text), Field(min_length=1)]
    site: Text = ""
    operator: Person
    instrument: Instrument
    procedures: list[ProcedureEntry] = Field(min_length=1)
    report: dict[str, Any] = Field(default_factory=dict)
    # files listed outside the campaign folder are refused unless this says true
    allow_outside: bool = False
    # ISO 14253-1 (docs/uncertainty.md): simple (a value within its limit conforms) or guarded
    # (the expanded uncertainty of the value decides conformance / nonconformance / inconclusive)
    decision_rule: Literal["simple", "guarded"] = "simple"


@dataclass(frozen=True)
class Campaign:
    folder: Path
    manifest: Manifest
    lines: dict = field(repr=False, compare=False)

    @property
    def manifest_path(self) -> Path:
        return self.folder / MANIFEST

    @property
    def store_path(self) -> Path:
        return self.folder / STORE

    def where(self, *loc: Union[str, int]) -> str:
        line = yamlfile.line_of(self.lines, loc)
        return f"{self.manifest_path}:{line}" if line else str(self.manifest_path)


def load_campaign(folder) -> Campaign:
    folder = Path(folder)
    path, data, lines = read_manifest(folder)
    manifest = plainvalid.validate(Manifest, data)
    if manifest is None:  # not plainly valid: pydantic judges it, and names what is wrong
        try:
            manifest = Manifest.model_validate(data)
        except ValidationError as exc:
            raise yamlfile.pydantic_error(exc, str(path), lines) from None
    campaign = Campaign(folder, manifest, lines)
    for i, proc in enumerate(manifest.procedures):  # bad sigma keys are bad input, said now
        for name in proc.stations:
            instrument_model(campaign, i, name)
    instrument_model(campaign)
    return campaign
