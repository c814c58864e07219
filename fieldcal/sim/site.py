"""`fieldcal simulate`: a site description becomes a complete campaign folder.

The site gives the true assembly coordinates of every point, each station's pose
(T_assembly_from_station: position in mm and intrinsic ZXY Euler angles in degrees), what it
sees, its level, the export layout and a seed. The noise is drawn from the campaign's own
instrument model (``instrument:``, the same keys as campaign.yaml: docs/uncertainty.md): each
reading's Hz, V and D, and each level reading (a levelled station is truly off level by the
model's sigma_level), so that what the campaign states about its uncertainty can be checked.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fieldcal import yamlfile
from fieldcal.core.instrument import ARCSEC, InstrumentModel, is_unknown
from fieldcal.core.transforms import Transform, rotation_aligning
from fieldcal.core.uncertainty import draw_level, draw_readings
from fieldcal.errors import InputError, RecipeError
from fieldcal.fileio import atomic_write
from fieldcal.procedure.load import load_recipe, resolve_path
from fieldcal.sim import exports

NOISE_MODELS = ("instrument", "AT901", "none")
# The former built-in AT901-class noise (docs/methods.md §10), as instrument-model keys; used when a
# site says noise: {model: AT901} and its instrument states no model of its own.
AT901_KEYS = {"sigma_hz_arcsec": 3.0e-6 / ARCSEC, "sigma_v_arcsec": 3.0e-6 / ARCSEC, "sigma_transverse_mm": 0.0075,
              "sigma_d_mm": 0.005, "sigma_d_ppm": 0.4}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class NoiseSpec(_Strict):
    """``instrument`` (draw from the site's instrument model), ``none`` (noise-free) or the
    older forms: ``AT901`` or a_d_mm, b_d, a_ang_urad, b_ang_mm_urad, which become the
    campaign's instrument model (written into campaign.yaml)."""

    model: Optional[str] = "instrument"
    a_d_mm: Optional[float] = None
    b_d: Optional[float] = None
    a_ang_urad: Optional[float] = None
    b_ang_mm_urad: Optional[float] = None


class SiteStation(_Strict):
    procedure: str
    station: str
    position: list[float] = Field(min_length=3, max_length=3)
    rotation_zxy_deg: list[float] = Field(default=[0.0, 0.0, 0.0], min_length=3, max_length=3)
    level: Literal["levelled", "up", "none"] = "none"
    sees: list[str] = Field(min_length=1)
    format: Literal["sa", "faro", "csv", "xlsx", "xyz"] = "sa"
    files: Literal["per-round", "single"] = "per-round"
    bad_round: Optional[int] = None   # a round with a blunder (for tests): +bad_offset_mm on the first point
    bad_offset_mm: float = 0.5


class SiteProcedure(_Strict):
    run: str
    parameters: dict = Field(default_factory=dict)


class Site(_Strict):
    campaign: str
    site: str = ""
    operator: dict = Field(default_factory=lambda: {"id": "sim", "name": "Simulated Operator"})
    instrument: dict = Field(default_factory=lambda: {"model": "Leica AT901 (simulated)", "serial": "SIM-0001"})
    seed: int = 0
    rounds: int = Field(default=3, ge=1)
    noise: NoiseSpec = Field(default_factory=NoiseSpec)
    points: dict[str, list[float]]
    procedures: list[SiteProcedure]
    stations: list[SiteStation]


def load_site(path) -> Site:
    data, lines = yamlfile.load(path)
    if not isinstance(data, dict):
        raise RecipeError("a site description is a YAML mapping", context=f"{path}:1")
    try:
        return Site.model_validate(data)
    except ValidationError as exc:
        raise yamlfile.pydantic_error(exc, str(path), lines) from None


def _instrument(site: Site) -> tuple[dict, InstrumentModel | None]:
    """(campaign.yaml instrument mapping, the model the noise is drawn from; None = noise-free)."""
    spec = site.noise
    mapping = dict(site.instrument)
    stated = InstrumentModel.from_mapping(mapping, "site instrument")
    legacy = None
    if spec.a_d_mm is not None:
        legacy = {"sigma_d_mm": spec.a_d_mm, "sigma_d_ppm": (spec.b_d or 0.0) * 1e6,
                  "sigma_hz_arcsec": (spec.a_ang_urad or 0.0) * 1e-6 / ARCSEC,
                  "sigma_v_arcsec": (spec.a_ang_urad or 0.0) * 1e-6 / ARCSEC,
                  "sigma_transverse_mm": (spec.b_ang_mm_urad or 0.0) * 1e-6}
    elif spec.model not in NOISE_MODELS:
        raise InputError(f"noise model {spec.model!r} is not known",
                         hint=f"use {', '.join(NOISE_MODELS)} or give a_d_mm, b_d, a_ang_urad, b_ang_mm_urad")
    elif spec.model == "AT901" and is_unknown(stated):
        legacy = AT901_KEYS
    if legacy is not None:
        if not is_unknown(stated) and spec.a_d_mm is not None:
            raise InputError("the site states both an instrument model and noise a_d_mm ...: give one",
                             hint="put the sigma_* keys under instrument:")
        mapping.update(legacy)
        stated = InstrumentModel.from_mapping(mapping, "site instrument")
    if spec.model == "none":
        return mapping, None
    if is_unknown(stated):
        raise InputError(f"the site's instrument {mapping.get('model')!r} states no uncertainty model",
                         hint="give a shipped model or the sigma_* keys under instrument:, or noise: {model: none}")
    return mapping, stated


def simulate(site: Site, out_dir) -> Path:
    """Write exports and campaign.yaml for ``site`` into ``out_dir`` (created; must be empty)."""

    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise InputError("the output folder is not empty", context=str(out), hint="give a new folder with --out")
    (out / "exports").mkdir(parents=True, exist_ok=True)
    _check_stations(site)
    rng = np.random.default_rng(site.seed)
    instrument, model = _instrument(site)
    manifest_procs = []
    by_proc: dict[str, dict] = {}
    for st in site.stations:
        unknown = [p for p in st.sees if p not in site.points]
        if unknown:
            raise InputError(f"station {st.procedure}/{st.station} sees unknown points: {', '.join(unknown)}")
        T_assembly_from_station = Transform.from_euler("ZXY", np.radians(st.rotation_zxy_deg), st.position)
        T_station = T_assembly_from_station.inverse()
        reported_up = T_station.apply_vectors([0.0, 0.0, 1.0])
        if st.level == "levelled":
            reported_up = np.array([0.0, 0.0, 1.0])
        if st.level != "none" and model is not None:
            # the level reading is off by the model's sigma_level: tilt the true station instead
            # of the reading, so a levelled station still says levelled: true
            true_up = draw_level(reported_up, model, rng)
            T_station = Transform(rotation_aligning(reported_up, true_up), np.zeros(3)) @ T_station
        truth = T_station.apply(np.array([site.points[p] for p in st.sees], dtype=float))
        rounds = []
        for k in range(1, site.rounds + 1):
            noisy = truth.copy() if model is None else draw_readings(truth, model, rng)
            if st.bad_round == k:
                noisy[0, 0] += st.bad_offset_mm
            rounds.append({p: tuple(v) for p, v in zip(st.sees, noisy.tolist())})
        files = _write(out, st, rounds)
        entry: dict = {"exports": files}
        if st.format == "csv":
            entry["units"] = "mm"
        if st.level == "levelled":
            entry["levelled"] = True
        elif st.level == "up":
            entry["level"] = {"up": [float(u) for u in reported_up]}
        by_proc.setdefault(st.procedure, {})[st.station] = entry
    for proc in site.procedures:
        manifest_procs.append({"run": proc.run, "parameters": dict(proc.parameters),
                               "stations": by_proc.get(proc.run, {})})
    manifest = {
        "campaign": site.campaign,
        "site": site.site,
        "operator": site.operator,
        "instrument": instrument,
        "procedures": manifest_procs,
    }
    text = (f"# Simulated campaign written by fieldcal simulate (seed {site.seed}, noise: "
            f"{'none' if model is None else 'from the instrument model'}).\n"
            + yamlfile.dump(manifest, sort_keys=False, allow_unicode=True))
    atomic_write(out / "campaign.yaml", text.encode("utf-8"))
    return out


def _check_stations(site: Site) -> None:
    """Every simulated station belongs to a listed procedure and is a station of its recipe."""

    runs = [p.run for p in site.procedures]
    recipes = {}
    for st in site.stations:
        if st.procedure not in runs:
            raise InputError(f"station {st.procedure}/{st.station}: procedure {st.procedure!r} is not in procedures:",
                             hint=f"procedures: {', '.join(runs)}")
        if st.procedure not in recipes:
            recipes[st.procedure] = load_recipe(resolve_path(st.procedure)).recipe
        names = list(recipes[st.procedure].stations)
        if st.station not in names:
            raise InputError(f"station {st.station!r} is not a station of {st.procedure} ({', '.join(names)})")


def _write(out: Path, st: SiteStation, rounds: list[dict]) -> list[str]:
    stem = f"{st.procedure}-{st.station}".lower()
    files = []
    if st.format == "sa" and st.files == "single":
        files.append((f"{stem}.txt", exports.spatialanalyzer(rounds, f"{st.station} (instrument)")))
    elif st.format == "csv" and st.files == "single":
        files.append((f"{stem}.csv", exports.csv_table(rounds)))
    elif st.format == "xlsx":
        files.append((f"{stem}.xlsx", exports.workbook(rounds, f"{st.procedure} station {st.station}")))
    else:
        for k, pts in enumerate(rounds, start=1):
            if st.format == "sa":
                files.append((f"{stem}-r{k}.txt", exports.spatialanalyzer([pts], f"{st.station} (instrument)")))
            elif st.format == "faro":
                files.append((f"{stem}-r{k}.txt", exports.faro_cam2(pts)))
            elif st.format == "csv":
                files.append((f"{stem}-r{k}.csv", exports.csv_table([pts])))
            else:
                files.append((f"{stem}-r{k}.xyz", exports.metrolog_xyz(pts, decimal_comma=(k % 2 == 0))))
    rel = []
    for name, data in files:
        atomic_write(out / "exports" / name, data)
        rel.append(f"exports/{name}")
    return rel
