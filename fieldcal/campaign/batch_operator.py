"""The batch operator: a run's data from campaign.yaml and the exports it lists, imported into
the store (one transaction per file) and read back by round. The guided operator
(fieldcal/guide/operator.py) shares the import helpers; both answer the engine's Operator
interface (fieldcal/procedure/run.py)."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from fieldcal.errors import InputError
from fieldcal.fileio import read_input
from fieldcal.io import ImportOptions, load_profile, read_export
from fieldcal.io.distances import read_distances
from fieldcal.io.sniff import VSTARS_ASSUMED, VSTARS_STORE_UNITS
from fieldcal.procedure.kinds.level import level_of


def export_options(campaign_folder: Path, data):
    """The import options of a station's campaign.yaml entry (profile, format, units, sheet)."""

    opts = load_profile(str(campaign_folder / data.profile)) if data.profile else ImportOptions()
    return opts.merged(format=data.format, units=data.units, sheet=data.sheet)


def export_path(campaign_folder: Path, rel_path: str) -> Path:
    path = Path(rel_path)
    return path if path.is_absolute() else campaign_folder / path


MAX_EXPORT_BYTES = 256 * 1024 * 1024


def _is_file(path: Path) -> bool:
    try:
        return path.is_file()
    except (OSError, ValueError):  # e.g. a name too long: read_input says so
        return True  # tracker exports are kilobytes to a few megabytes


def listed_export(campaign_folder: Path, rel_path: str, where: str, allow_outside: bool = False) -> Path:
    """The path of a file campaign.yaml lists, refused (exit 2, naming the line) when it lies
    outside the campaign folder (symbolic links followed) unless the manifest says
    ``allow_outside: true``: whatever a run imports stays in the append-only store for good."""
    if "\0" in rel_path:
        raise InputError(f"the file name {rel_path!r} contains a NUL byte", context=where)
    path = export_path(campaign_folder, rel_path)
    if not allow_outside:
        try:
            inside = path.resolve().is_relative_to(Path(campaign_folder).resolve())
        except (OSError, RuntimeError, ValueError):
            inside = False
        if not inside:
            raise InputError(f"{rel_path} is outside the campaign folder", context=where,
                             hint="copy it into the campaign folder (e.g. exports/), or set "
                                  "allow_outside: true in campaign.yaml")
    return path


def import_export(store, campaign_folder: Path, rel_path: str, procedure: str, station: str, data, actor: str,
                  where: str, dedupe: bool = True, reimport: bool = False, allow_outside: bool = False) -> int | None:
    """Import one export file for a station, unless these bytes are already imported there.

    One store transaction per file: the raw bytes, the import row and all its observations.
    Rounds continue after the rounds already stored for the station. Returns the import id
    (None when it was already there; ``dedupe=False`` imports them again). Bytes whose import
    was superseded (undone, remeasured) count as already there unless ``reimport``.
    """

    path = listed_export(campaign_folder, rel_path, where, allow_outside)
    try:
        raw = read_input(path, MAX_EXPORT_BYTES, where)
    except InputError as exc:
        if exc.message.endswith("file not found"):
            raise InputError(f"export not found: {path}", context=where,
                             hint="check the path under exports: (relative to the campaign folder)") from None
        raise
    sha = hashlib.sha256(raw).hexdigest()
    current = store.imports(procedure=procedure, station=station, include_superseded=not reimport)
    if dedupe and any(imp.raw_sha256 == sha for imp in current):
        return None
    try:
        result = read_export(str(path), export_options(campaign_folder, data))
    except InputError as exc:
        if (exc.hint or "").startswith("state the units"):  # the CLI's --units is not how a campaign says it
            exc.hint = (f"state them in campaign.yaml under the station: {station}: {{units: mm}} (or m, in), "
                        "or a profile: whose units: says it")
        raise
    return store_import(store, path.name, raw, result, procedure, station, data.rename, actor)


def store_import(store, filename: str, raw: bytes, result, procedure: str, station: str, rename: dict,
                 actor: str, offset: int | None = None) -> int:
    """Store a read export (``result`` of read_export over ``raw``) as one import of the station.

    The export's round r becomes the station's round ``offset + r``; ``offset`` defaults to the
    last round already stored (batch: files are rounds in order). The guided session passes
    the round it is prompting for, minus one, so that a partly measured round is filled.
    The observations go to the store as columns, from the result's arrays: no per-row objects.
    """
    if offset is None:
        offset = store.last_round(procedure, station)
    units = VSTARS_STORE_UNITS if VSTARS_ASSUMED in result.reason and result.units == "mm" else result.units
    cols = observation_columns(result, rename, offset)
    sha = store.add_raw_file(filename, raw, actor=actor)
    return store.add_import(procedure, station, None, sha, result.format, units, cols, actor=actor)


def observation_columns(result, rename: dict, offset: int) -> dict[str, list]:
    """The store's columns of an import result (store/rows.py COLUMNS): names renamed, rounds
    after ``offset``, xyz and sigma (a row with a NaN has none) in mm, and each row's
    provenance: its line, the column of x and the text of every value read
    ("sheet S: x=.. | y=.. | z=..")."""
    n = len(result)
    names = list(result.names)
    if rename:
        names = [rename.get(p, p) for p in names]
    x, y, z = (result.xyz[:, k].tolist() for k in range(3)) if n else ([], [], [])
    sx = sy = sz = [None] * n
    if result.sigma is not None and n:
        given = ~np.isnan(result.sigma).any(axis=1)
        sx, sy, sz = ([v if g else None for v, g in zip(result.sigma[:, k].tolist(), given.tolist())]
                      for k in range(3))
    column, text, time, comment = [], [], [], []
    fi = result.file_index
    for k, table in enumerate(result.tables):
        count = int(np.count_nonzero(fi == k)) if n else 0
        sheets = table.sheets or [""] * count
        locate = table.locate
        fields = table.fields
        if locate is None:
            column += [None] * count
            text += [f"sheet {sh}: " if sh else "" for sh in sheets[:count]]
        else:
            ix = fields.index("x") if "x" in fields else None
            for local in range(count):
                found = [locate(local, f) for f in fields]
                column.append(found[ix][1] if ix is not None else None)
                sh = sheets[local]
                text.append((f"sheet {sh}: " if sh else "") + _line_text(fields, found))
        time += [t or None for t in table.time[:count]] if table.time else [None] * count
        comment += [c or None for c in table.comment[:count]] if table.comment else [None] * count
    return {"point": names, "round": (result.rounds.astype(np.int64) + offset).tolist(), "x": x, "y": y, "z": z,
            "sx": sx, "sy": sy, "sz": sz, "line": result.lines.astype(np.int64).tolist(), "column": column,
            "text": text, "time": time, "comment": comment}


def _line_text(fields, found) -> str:
    try:
        return " | ".join(f"{k}={p[2]}" for k, p in zip(fields, found))
    except Exception:  # noqa: BLE001 - provenance text is best effort, never blocks an import
        return ""


def rounds_from_store(store, procedure: str, station: str, points: list[str], rounds: int, where: str) -> dict:
    """Per round {point: [x, y, z]} for the station, checked complete for ``rounds`` rounds."""
    by_round: dict[int, dict] = {}
    imports = set()
    for rnd, point, x, y, z, iid in store.observed_points(procedure, station):
        d = by_round.setdefault(rnd, {})
        if point in d:
            raise InputError(f"station {station}: point {point} twice in round {rnd}", context=where)
        d[point] = [x, y, z]
        imports.add(iid)
    if not by_round:
        raise InputError(f"station {station}: no observations imported", context=where,
                         hint="list the station's exports in campaign.yaml")
    out = []
    for k in sorted(by_round):
        have = by_round[k]
        missing = [p for p in points if p not in have]
        if missing:
            found = sorted(have)
            shown = ", ".join(found[:12]) + (f" and {len(found) - 12} more" if len(found) > 12 else "")
            raise InputError(
                f"station {station}: round {k} lacks {', '.join(missing)}; the names found in round {k}: "
                f"{shown or 'none'}", context=where,
                hint="measure the missing points, or map export names with rename: in campaign.yaml",
            )
        out.append({p: have[p] for p in points})
    if len(out) < rounds:
        raise InputError(f"station {station}: {len(out)} round(s) imported, the recipe asks for {rounds}",
                         context=where, hint="add the missing rounds' exports")
    return {"rounds": out, "imports": sorted(imports)}


SYNC_REASON = "campaign.yaml:"  # supersessions the batch operator makes when the manifest changes


class BatchOperator:
    """Data from campaign.yaml and its exports; no prompts."""

    actor = "batch"
    group_writes = True  # nobody is waiting on a batch step's single records (procedure/run.py)

    def __init__(self, campaign, store) -> None:
        self.campaign = campaign
        self.store = store

    def _data(self, ctx, station: str):
        entry = self.campaign.manifest.procedures[ctx.index]
        data = entry.stations.get(station)
        if data is None:
            raise InputError(
                f"no data for station {station} in campaign.yaml",
                context=self.campaign.where("procedures", ctx.index),
                hint=f"add stations: {{{station}: {{exports: [...]}}}}",
            )
        return data

    def station(self, ctx, step) -> dict:
        return {}

    def level(self, ctx, step) -> dict:
        data = self._data(ctx, step["station"])
        lv = level_of(data)
        if lv is None:
            raise InputError(
                f"station {step['station']} needs a level (the recipe says level: required)",
                context=self.campaign.where("procedures", ctx.index, "stations", step["station"]),
                hint="add levelled: true, level: {up: [ux, uy, uz]} or level: {tilt_x: .., tilt_y: .., unit: mrad}",
            )
        up, source = lv
        return {"up": up, "source": source}

    def measurements(self, ctx, step, points, rounds) -> dict:
        station = step["station"]
        data = self._data(ctx, station)
        where = self.campaign.where("procedures", ctx.index, "stations", station)
        history = self.store.imports(procedure=ctx.procedure, station=station, include_superseded=True)
        if any(imp.actor != self.actor or (imp.superseded_by is not None
                                           and not (imp.supersede_reason or "").startswith(SYNC_REASON))
               for imp in history):
            # measured (or corrected) in a guided session: the store is the record of this
            # station, campaign.yaml's export list is not applied again
            try:
                return rounds_from_store(self.store, ctx.procedure, station, points, rounds, where)
            except InputError as exc:
                exc.hint = f"this station was measured in a guided session: fieldcal guide {self.campaign.folder}"
                raise
        self._sync(ctx, station, data)
        return rounds_from_store(self.store, ctx.procedure, station, points, rounds, where)

    def _sync(self, ctx, station: str, data) -> None:
        """Make the station's imports follow campaign.yaml: files are rounds in the order listed.

        Already imported files are kept; when the import options (format, units, profile,
        sheet, rename) or a listed file changed, the imports from there on are superseded
        (kept, with the reason) and the listed files imported again.
        """
        proc = ctx.procedure
        done = self.store.imports(procedure=proc, station=station)
        options = {"format": data.format, "units": data.units, "profile": data.profile, "sheet": data.sheet,
                   "rename": dict(sorted(data.rename.items()))}
        key = f"import-options/{proc}/{station}"
        stored = self.store.meta_get(key)
        keep, why = len(done), ""
        if done and stored is not None and stored != options:
            keep, why = 0, "import options changed (format, units, profile, sheet or rename)"
        else:
            for k, rel in enumerate(data.exports[:len(done)]):
                w = self.campaign.where("procedures", ctx.index, "stations", station, "exports", k)
                path = listed_export(self.campaign.folder, rel, w, self.campaign.manifest.allow_outside)
                if _is_file(path) and hashlib.sha256(read_input(path, MAX_EXPORT_BYTES, w)).hexdigest() \
                        != done[k].raw_sha256:
                    keep, why = k, f"the export listed at position {k + 1} changed ({rel})"
                    break
            else:
                if len(done) > len(data.exports):
                    keep, why = len(data.exports), "exports were removed from the list"
        for imp in done[keep:]:
            self.store.supersede_import(imp.id, f"{SYNC_REASON} {why}", self.actor)
        if stored != options:
            self.store.meta_set(key, options, actor=self.actor)
        for k, rel in enumerate(data.exports):
            if k < keep:
                continue
            w = self.campaign.where("procedures", ctx.index, "stations", station, "exports", k)
            # byte-identical rounds are imported as given (dedupe=False)
            import_export(self.store, self.campaign.folder, rel, proc, station, data, self.actor, w,
                          dedupe=False, allow_outside=self.campaign.manifest.allow_outside)

    def distances(self, ctx, step) -> dict:
        """The station-to-station distance table named by the station's ``distances:`` entry."""

        station = step["station"]
        data = self._data(ctx, station)
        rel = data.distances or (data.exports[0] if data.exports else None)
        where = self.campaign.where("procedures", ctx.index, "stations", station)
        if rel is None:
            raise InputError(f"station {station}: no distance table", context=where,
                             hint="add distances: exports/distances.csv (from,to,distance[,sigma] in mm)")
        path = listed_export(self.campaign.folder, rel, where, self.campaign.manifest.allow_outside)
        if not os.path.lexists(path):
            raise InputError(f"distance table not found: {path}", context=where)
        raw = read_input(path, MAX_EXPORT_BYTES, where)
        sha = self.store.add_raw_file(path.name, raw, actor=self.actor)
        records = read_distances(str(path))
        return {"records": [list(r) for r in records], "file": str(rel), "sha256": sha}

    def show(self, ctx, step, report) -> None:
        return None
