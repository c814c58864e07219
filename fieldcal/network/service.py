"""``fieldcal adjust`` and ``fieldcal export gama``: network.yaml -> imports -> the core adjustment
(docs/network.md). One library call per command:

    from fieldcal.network.service import run_adjust
    out = run_adjust("network.yaml", alpha=0.05, snoop=True, csv_dir=None)
    out.json, out.ok, out.result
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldcal.campaign.batch_operator import export_options, export_path
from fieldcal.core.instrument import InstrumentModel
from fieldcal.core.network import (
    Adjustment,
    Datum,
    Distances,
    Network,
    Options,
    StationSpec,
    adjust,
)
from fieldcal.core.network.assemble import network_of, shot_covariance, station_spec
from fieldcal.errors import FieldcalError, InputError
from fieldcal.io import read_exports
from fieldcal.io.distances import read_distances
from fieldcal.io.pointtable import load_point_table
from fieldcal.network.config import NetworkFile, load_network_file, where
from fieldcal.network.report import to_json, write_csv
from fieldcal.procedure.kinds.level import level_of


@dataclass
class Loaded:
    path: str
    spec: NetworkFile
    network: Network
    instruments: dict        # station -> InstrumentModel
    files: dict              # station -> list of export paths


def _instrument(spec: NetworkFile, name: str, data, path, lines):
    base = InstrumentModel.from_mapping(spec.instrument or {}, where(path, lines, "instrument"))
    if data.instrument is not None:
        return base.overridden(data.instrument, where(path, lines, "stations", name, "instrument"))
    return base


def _station_spec(name: str, data, model, path, lines) -> StationSpec:
    if data.levelled:
        return station_spec(name, "levelled", model, data.range_scale)
    lv = level_of(data)
    return station_spec(name, None if lv is None else lv[0], model, data.range_scale)


def _read_station(folder: Path, name: str, data, path, lines):
    """(names, xyz (n, 3) mm, sigma (n, 3) or None, where list) of one station's exports."""

    ctx = where(path, lines, "stations", name, "exports")
    if not data.exports:
        raise InputError(f"station {name} lists no exports", context=ctx, hint="exports: [file.csv, ...]")
    files = [str(export_path(folder, f)) for f in data.exports]
    for f in files:
        if not Path(f).is_file():
            raise InputError(f"export not found: {f}", context=ctx, hint="paths are relative to network.yaml")
    opts = export_options(folder, data).merged(angles=data.angles, hz=data.hz, vertical=data.vertical)
    try:
        res = read_exports(files, opts)
    except FieldcalError as exc:
        raise type(exc)(f"station {name}: {exc.message}", context=exc.context or ctx, hint=exc.hint) from None
    labels = res.station_names()
    if len(labels) > 1:
        raise InputError(f"station {name}: the exports hold several stations ({', '.join(labels)})",
                         context=ctx, hint="give each station its own exports")
    names = [data.rename.get(n, n) for n in res.names]
    seen: dict = {}
    for i, n in enumerate(names):
        key = (int(res.file_index[i]), n)
        if key in seen:
            f = res.files[key[0]].path
            raise InputError(f"point {n} appears twice in one export (lines {int(res.lines[seen[key]])} and "
                             f"{int(res.lines[i])}): a point is shot once per export",
                             context=f"{f}:{int(res.lines[i])}",
                             hint="put repeated shots in separate export files, or rename one of them")
        seen[key] = i
    wh = [f"{res.files[int(k)].path}:{int(ln)}" for k, ln in zip(res.file_index, res.lines)]
    return names, np.asarray(res.xyz, float), res.sigma, wh, files


def _nominals(folder: Path, spec, path, lines, key: str):
    entry = getattr(spec.datum, key)
    file, units, sigma = (entry, None, None) if isinstance(entry, str) else (entry.file, entry.units, entry.sigma_mm)
    p = Path(file)
    p = p if p.is_absolute() else folder / p
    if not p.is_file():
        raise InputError(f"nominal file not found: {p}", context=where(path, lines, "datum", key))
    ps = load_point_table(str(p), units=units)
    xyz = {n: np.asarray(ps.xyz[i], float) for i, n in enumerate(ps.names)}
    cov = {}
    if key == "weighted":
        for i, n in enumerate(ps.names):
            if sigma is not None:
                cov[n] = np.eye(3) * sigma ** 2
            elif ps.sigma is not None and np.all(np.isfinite(ps.sigma[i])) and np.all(ps.sigma[i] > 0):
                cov[n] = np.diag(np.asarray(ps.sigma[i], float) ** 2)
            else:
                raise InputError(f"weighted datum: no sigma for nominal {n}", context=where(path, lines, "datum"),
                                 hint="give weighted: {file: ..., sigma_mm: 0.02} or sigma columns in the file")
    return xyz, cov


def _distances(folder: Path, spec, index: dict, path, lines) -> Distances:
    rows = []
    for k, f in enumerate(spec.distances):
        p = Path(f)
        p = p if p.is_absolute() else folder / p
        if not p.is_file():
            raise InputError(f"distance file not found: {p}", context=where(path, lines, "distances", k))
        for a, b, d, s, wh in read_distances(str(p)):
            for n in (a, b):
                if n not in index:
                    raise InputError(f"distance between {a} and {b}: point {n} is not shot from any station",
                                     context=wh)
            if s is None or not s > 0:
                raise InputError(f"distance {a}-{b} has no sigma > 0", context=wh,
                                 hint="a distance table needs from,to,distance,sigma (mm)")
            rows.append((index[a], index[b], d, s, wh))
    if not rows:
        return Distances.empty()
    i, j, d, s, wh = zip(*rows)
    return Distances(np.array(i), np.array(j), np.array(d, float), np.array(s, float), list(wh))


def load_network(path: str) -> Loaded:
    spec, lines = load_network_file(path)
    folder = Path(path).resolve().parent
    instruments, files, stations = {}, {}, []
    for name, data in spec.stations.items():
        model = _instrument(spec, name, data, path, lines)
        instruments[name] = model
        names, xyz, sigma, wh, files[name] = _read_station(folder, name, data, path, lines)
        cov = shot_covariance(name, names, xyz, sigma, model, wh, where(path, lines, "instrument"))
        stations.append((_station_spec(name, data, model, path, lines), names, xyz, cov, wh))
    kind = spec.datum.kind
    ctx = where(path, lines, "datum")
    if kind == "free":
        datum = Datum("free", None if spec.datum.free == "all" else list(spec.datum.free))
    elif kind == "station":
        datum = Datum("station", station=spec.datum.station)
    else:
        xyz_n, cov_n = _nominals(folder, spec, path, lines, kind)
        datum = Datum(kind, nominal=xyz_n, nominal_cov=cov_n)
    net = network_of(spec.network, stations, datum, ctx)
    net.distances = _distances(folder, spec, {n: j for j, n in enumerate(net.point_names)}, path, lines)
    return Loaded(path, spec, net, instruments, files)


@dataclass
class AdjustOutput:
    result: Adjustment
    json: dict
    loaded: Loaded

    @property
    def ok(self) -> bool:
        return self.result.ok()


def run_adjust(path: str, alpha: float = 0.05, snoop: bool = True, csv_dir: str | None = None) -> AdjustOutput:
    if not 0 < alpha < 1:
        raise InputError(f"--alpha must be between 0 and 1, got {alpha}")
    loaded = load_network(path)
    opt = Options(alpha=alpha, snoop=snoop, variance_components=loaded.spec.variance_components,
                  max_iterations=loaded.spec.max_iterations)
    try:
        res = adjust(loaded.network, opt)
    except FieldcalError as exc:
        raise type(exc)(exc.message, context=exc.context or _context(loaded, exc), hint=exc.hint) from None

    js = to_json(res, loaded)
    if csv_dir:
        try:
            write_csv(res, csv_dir)
        except OSError as exc:
            raise InputError(f"cannot write the CSV files: {exc.strerror or exc}", context=str(csv_dir),
                             hint="--csv names a folder (it is created)") from None
    return AdjustOutput(res, js, loaded)


def _context(loaded: Loaded, exc) -> str:
    msg = exc.message
    if "datum" in msg:
        return loaded.network.context
    return loaded.path


__all__ = ["run_adjust", "load_network", "network_of", "shot_covariance", "station_spec", "AdjustOutput", "Loaded"]
