"""`fieldcal simulate`: a site description becomes a complete campaign folder.

The site gives the true assembly coordinates of every point, each station's pose
(T_assembly_from_station: position in mm and intrinsic ZXY Euler angles in degrees), what it
sees, its level, the export layout, the instrument noise model (domain.md §10) and a seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fieldcal.core.transforms import Transform
from fieldcal.core.uncertainty import AT901, PERFECT, TrackerNoise, simulate_readings
from fieldcal.errors import InputError, RecipeError
from fieldcal import yamlfile
from fieldcal.fileio import atomic_write
from fieldcal.sim import exports

NOISE_MODELS = {"AT901": AT901, "none": PERFECT}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class NoiseSpec(_Strict):
    model: Optional[str] = "AT901"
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


def _noise(spec: NoiseSpec) -> TrackerNoise:
    if spec.a_d_mm is not None:
        return TrackerNoise(spec.a_d_mm, spec.b_d or 0.0, (spec.a_ang_urad or 0.0) * 1e-6,
                            (spec.b_ang_mm_urad or 0.0) * 1e-6, name="site noise model")
    if spec.model not in NOISE_MODELS:
        raise InputError(f"noise model {spec.model!r} is not known", hint=f"use {', '.join(NOISE_MODELS)} or give a_d_mm ...")
    return NOISE_MODELS[spec.model]


def simulate(site: Site, out_dir) -> Path:
    """Write exports and campaign.yaml for ``site`` into ``out_dir`` (created; must be empty)."""

    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise InputError("the output folder is not empty", context=str(out), hint="give a new folder with --out")
    (out / "exports").mkdir(parents=True, exist_ok=True)
    _check_stations(site)
    rng = np.random.default_rng(site.seed)
    noise = _noise(site.noise)
    manifest_procs = []
    by_proc: dict[str, dict] = {}
    for st in site.stations:
        unknown = [p for p in st.sees if p not in site.points]
        if unknown:
            raise InputError(f"station {st.procedure}/{st.station} sees unknown points: {', '.join(unknown)}")
        T_assembly_from_station = Transform.from_euler("ZXY", np.radians(st.rotation_zxy_deg), st.position)
        T_station = T_assembly_from_station.inverse()
        truth = T_station.apply(np.array([site.points[p] for p in st.sees], dtype=float))
        rounds = []
        for k in range(1, site.rounds + 1):
            noisy = simulate_readings(truth, noise, rng)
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
            up = T_station.apply_vectors([0.0, 0.0, 1.0])
            entry["level"] = {"up": [float(u) for u in up]}
        by_proc.setdefault(st.procedure, {})[st.station] = entry
    for proc in site.procedures:
        manifest_procs.append({"run": proc.run, "parameters": dict(proc.parameters), "stations": by_proc.get(proc.run, {})})
    manifest = {
        "campaign": site.campaign,
        "site": site.site,
        "operator": site.operator,
        "instrument": site.instrument,
        "procedures": manifest_procs,
    }
    text = (f"# Simulated campaign written by fieldcal simulate (seed {site.seed}, noise: {noise.name}).\n"
            + yamlfile.dump(manifest, sort_keys=False, allow_unicode=True))
    atomic_write(out / "campaign.yaml", text.encode("utf-8"))
    return out


def _check_stations(site: Site) -> None:
    """Every simulated station belongs to a listed procedure and is a station of its recipe."""
    from fieldcal.procedure.load import load_recipe, resolve_path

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
