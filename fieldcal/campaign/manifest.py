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

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from fieldcal.errors import RecipeError
from fieldcal import yamlfile

MANIFEST = "campaign.yaml"
STORE = "fieldcal.db"

ANGLE_UNITS = {"rad": 1.0, "mrad": 1e-3, "urad": 1e-6, "deg": 3.141592653589793 / 180.0,
               "arcsec": 3.141592653589793 / 648000.0, "gon": 3.141592653589793 / 200.0}
# Tilt units: the angle units and mm/m, the slope electronic levels show (angle = atan(slope)).
TILT_UNITS = tuple(ANGLE_UNITS) + ("mm/m",)
# A tilt beyond this is refused (docs/operator.md, Tilt signs): larger than the working range of
# trackers' built-in levels and of precision electronic levels; such a station is relevelled.
COMPENSATOR_RANGE_RAD = 3e-3
TILT_SIGNS = ("tilt_x and tilt_y are right-hand rotations of the station about its own x and y axes: "
              "positive tilt_x raises the +Y side (z tips to -Y), positive tilt_y lowers the +X side "
              "(z tips to +X)")


def tilt_rad(value: float, unit: str | None, label: str = "tilt") -> float:
    """One tilt reading in rad, from its value and unit (never assumed: None is refused), checked
    against the compensator range. Raises ValueError with a one-line message."""
    import math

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


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _text(v):
    """YAML reads an unquoted serial number such as 392108 as an int: keep it as text."""
    if isinstance(v, bool):
        return v
    return str(v) if isinstance(v, (int, float)) else v


Text = Annotated[str, BeforeValidator(_text)]


class Person(_Strict):
    id: Text
    name: Text


class Instrument(_Strict):
    """The campaign's tracker: model and serial, and its uncertainty model (docs/uncertainty.md):
    ``model`` a shipped model name, or the sigma_* keys (standard uncertainties, k = 1)."""

    model: Text
    serial: Text
    sigma_hz_arcsec: Optional[float] = None
    sigma_v_arcsec: Optional[float] = None
    sigma_transverse_mm: Optional[float] = None
    sigma_d_mm: Optional[float] = None
    sigma_d_ppm: Optional[float] = None
    sigma_level_arcsec: Optional[float] = None

    def mapping(self) -> dict:
        return {k: v for k, v in self.model_dump().items() if v is not None}


class StationInstrument(_Strict):
    """A station's own instrument (overrides the campaign's): any of the same keys."""

    model: Optional[Text] = None
    serial: Optional[Text] = None
    sigma_hz_arcsec: Optional[float] = None
    sigma_v_arcsec: Optional[float] = None
    sigma_transverse_mm: Optional[float] = None
    sigma_d_mm: Optional[float] = None
    sigma_d_ppm: Optional[float] = None
    sigma_level_arcsec: Optional[float] = None

    def mapping(self) -> dict:
        return {k: v for k, v in self.model_dump().items() if v is not None}


class Level(_Strict):
    """One of: up (gravity-up in the station frame), or two tilt readings with their unit."""

    up: Optional[list[float]] = Field(default=None, min_length=3, max_length=3)
    tilt_x: Optional[float] = None
    tilt_y: Optional[float] = None
    unit: Optional[Literal["rad", "mrad", "urad", "deg", "arcsec", "gon", "mm/m"]] = None

    @model_validator(mode="after")
    def _one_form(self):
        import math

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
    path = folder / MANIFEST
    if not folder.is_dir():
        raise RecipeError("no such campaign folder", context=str(folder), hint="fieldcal campaign new DIR writes one")
    if not path.is_file():
        raise RecipeError(f"no {MANIFEST} in the campaign folder", context=str(folder),
                          hint="fieldcal campaign new DIR writes a commented template")
    data, lines = yamlfile.load(path)
    if not isinstance(data, dict):
        raise RecipeError("campaign.yaml must be a mapping (campaign, site, operator, instrument, procedures)",
                          context=f"{path}:1")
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


def level_up(data: StationData):
    """(up, source) from a station's level entry, or None when none is given."""
    from fieldcal.core.frames import up_from_tilts

    if data.levelled:
        return [0.0, 0.0, 1.0], "levelled station (tilt 0)"
    if data.level is None:
        return None
    if data.level.up is not None:
        return list(data.level.up), "up vector"
    lv = data.level
    up = up_from_tilts(tilt_rad(lv.tilt_x, lv.unit, "tilt_x"), tilt_rad(lv.tilt_y, lv.unit, "tilt_y"))
    return up.tolist(), f"tilts x {data.level.tilt_x:g} y {data.level.tilt_y:g} {data.level.unit}"


def instrument_model(campaign: Campaign, index: int | None = None, station: str | None = None):
    """The instrument model of a campaign, or of one station of its procedure ``index`` (the
    station's ``instrument:`` overrides the campaign's). An UnknownInstrument when the model is
    not shipped and no sigma is stated (then no uncertainty is stated)."""
    from fieldcal.core.instrument import InstrumentModel

    man = campaign.manifest
    model = InstrumentModel.from_mapping(man.instrument.mapping(), campaign.where("instrument"))
    if index is None or station is None:
        return model
    data = man.procedures[index].stations.get(station)
    if data is None or data.instrument is None:
        return model
    return model.overridden(data.instrument.mapping(),
                            campaign.where("procedures", index, "stations", station, "instrument"))
