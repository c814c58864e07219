"""Observations and import results, with the provenance of every value.

An importer fills a :class:`Table` (columns: names, ``xyz : (N, 3) float, mm`` in the station
frame, sigmas, stations, rounds, line numbers) and wraps it in an :class:`ImportResult`. The
per-row :class:`Observation` objects are built on demand: a 200,000-row export stays a few
numpy arrays until someone asks for them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Callable

import numpy as np

from fieldcal.errors import InputError
from fieldcal.measured import MeasuredPoint
from fieldcal.points import PointSet

FIELDS = ("x", "y", "z")


@dataclass(frozen=True, slots=True)
class Source:
    """Where a row came from: file path, SHA-256 of its bytes, line (or sheet row)."""

    file: str
    sha256: str
    line: int
    sheet: str = ""


@dataclass(frozen=True, slots=True)
class Provenance:
    """One value's origin: file, SHA-256, line, 1-based column and the original text."""

    file: str
    sha256: str
    line: int
    column: int
    text: str
    sheet: str = ""

    def context(self) -> str:
        where = f"{self.file}[{self.sheet}]" if self.sheet else self.file
        return f"{where}:{self.line}:{self.column}"


@dataclass(frozen=True, slots=True)
class Observation(MeasuredPoint):
    """One measured point as read (see :class:`~fieldcal.measured.MeasuredPoint`), with time,
    comment and where it came from.

    values: provenance of each value read (``field -> Provenance``), see :meth:`provenance`
    """

    time: str
    comment: str
    source: Source
    values: tuple[tuple[str, Provenance], ...] = ()

    def provenance(self, name: str) -> Provenance:
        for key, prov in self.values:
            if key == name:
                return prov
        raise KeyError(name)


# locate(row, field) -> (line, column, text); field is one of the names in Table.fields
Locator = Callable[[int, str], tuple[int, int, str]]


@dataclass
class Table:
    """Columns of one file's observations (built by an importer, then frozen in a result)."""

    names: list[str]
    xyz: np.ndarray
    lines: np.ndarray
    stations: list[str]
    sigma: np.ndarray | None = None
    rounds: np.ndarray | None = None  # explicit rounds (a column or a sheet), else by repetition
    time: list[str] | None = None
    comment: list[str] | None = None
    sheets: list[str] | None = None
    fields: tuple[str, ...] = FIELDS
    locate: Locator | None = None
    frame: str = ""
    warnings: tuple[str, ...] = ()  # the reader's own (a vertical-angle convention that looks wrong ...)
    distinct_names: int | None = None  # len(set(names)) when the reader has counted it


@dataclass(frozen=True)
class SourceFile:
    """A file as read: its path, its bytes (kept bit-exact for the store) and their SHA-256."""

    path: str
    sha256: str
    raw: bytes = field(repr=False)


@dataclass(frozen=True)
class ImportResult:
    """What an import produced: format, units, reason, warnings and the observations.

    Columns over all files: ``xyz : (N, 3) float, mm`` in each station's frame, ``sigma``
    (N, 3) mm with NaN where not given (or None), ``rounds`` (N,) 1-based, ``lines`` (N,).
    """

    format: str
    units: str
    reason: str
    files: tuple[SourceFile, ...]
    names: tuple[str, ...]
    xyz: np.ndarray
    sigma: np.ndarray | None
    stations: tuple[str, ...]
    rounds: np.ndarray
    lines: np.ndarray
    file_index: np.ndarray
    warnings: tuple[str, ...] = ()
    frame: str = ""
    tables: tuple[Table, ...] = field(default=(), repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def sha256(self) -> str:
        return self.files[0].sha256

    @property
    def raw(self) -> bytes:
        return self.files[0].raw

    def round_numbers(self) -> list[int]:
        if len(self.rounds) and self.rounds.min() == self.rounds.max():  # one round: no set of 200,000
            return [int(self.rounds[0])]
        return sorted(set(self.rounds.tolist()))  # (np.unique would import numpy.ma: start-up)

    def station_names(self) -> list[str]:
        return list(self._station_names)

    @cached_property
    def _station_names(self) -> tuple[str, ...]:  # (the result is frozen: once per result)
        return tuple(dict.fromkeys(self.stations))

    @cached_property
    def point_count(self) -> int:
        """How many distinct point names the import holds."""
        return len(set(self.names))

    def _groups(self) -> dict[tuple[str, int], list[int]]:
        out: dict[tuple[str, int], list[int]] = {}
        for i, (st, rd) in enumerate(zip(self.stations, self.rounds.tolist())):
            out.setdefault((st, rd), []).append(i)
        return out

    def rounds_of(self, station: str | None = None) -> list[int]:
        station = self._station(station)
        return sorted(rd for st, rd in self._groups() if st == station)

    def _files_text(self) -> str:
        """The files of the import, for the context of an error about it."""
        return ", ".join(f.path for f in self.files)

    def _station(self, station: str | None) -> str:
        stations = self.station_names()
        if station is not None:
            if station not in stations:
                raise InputError(f"no station {station!r} in the import",
                                 context=self._files_text(), hint=f"stations: {', '.join(stations)}")
            return station
        if len(stations) > 1:
            raise InputError(f"the import holds {len(stations)} stations: {', '.join(stations)}",
                             context=self._files_text(), hint="choose one station")
        return stations[0] if stations else ""

    def pointset(self, round: int = 1, station: str | None = None) -> PointSet:
        """The points of one round (and station) as a :class:`PointSet` in mm."""
        station = self._station(station)
        idx = self._groups().get((station, int(round)))
        if not idx:
            raise InputError(f"no observations for station {station!r} round {round}",
                             context=self._files_text(),
                             hint=f"rounds present: {', '.join(map(str, self.rounds_of(station)))}")
        sig = None
        if self.sigma is not None and not np.isnan(self.sigma[idx]).any():
            sig = self.sigma[idx]
        src = self.files[int(self.file_index[idx[0]])].path
        return PointSet(tuple(self.names[i] for i in idx), self.xyz[idx], sig, station, src)

    def pointsets(self, station: str | None = None) -> list[PointSet]:
        """One :class:`PointSet` per round of ``station``, in round order."""
        return [self.pointset(r, station) for r in self.rounds_of(station)]

    def observation(self, i: int, values: bool = True) -> Observation:
        k = int(self.file_index[i])
        f, table = self.files[k], self.tables[k]
        local = i - int(np.searchsorted(self.file_index, k))
        sheet = table.sheets[local] if table.sheets else ""
        sig = None
        if self.sigma is not None and not np.isnan(self.sigma[i]).any():
            sig = (float(self.sigma[i, 0]), float(self.sigma[i, 1]), float(self.sigma[i, 2]))
        provs: tuple = ()
        if values and table.locate is not None:
            provs = tuple((name, Provenance(f.path, f.sha256, *table.locate(local, name), sheet))
                          for name in table.fields)
        x, y, z = (float(v) for v in self.xyz[i])
        return Observation(self.stations[i], self.names[i], int(self.rounds[i]), x, y, z, sig,
                           table.time[local] if table.time else "",
                           table.comment[local] if table.comment else "",
                           Source(f.path, f.sha256, int(self.lines[i]), sheet), provs)

    @cached_property
    def observations(self) -> tuple[Observation, ...]:
        """Every row as an :class:`Observation`, built once on first access (the result is
        frozen, so the rows never change); ``iter_observations`` streams them instead."""
        return tuple(self.iter_observations())

    def iter_observations(self, values: bool = True):
        for i in range(len(self)):
            yield self.observation(i, values)


def assign_rounds(names, stations, explicit, offsets: dict[str, int], where, distinct_names: int | None = None
                  ) -> np.ndarray:
    """Rounds for one file: explicit ones checked for duplicates, else repetition order.

    A name repeated at a station starts a new round (rounds in file order); ``offsets`` holds
    the last round of each station from earlier files (files are rounds in the order given).
    ``distinct_names``: ``len(set(names))`` when the caller has counted it.
    """
    n = len(names)
    out = np.empty(n, dtype=np.int64)
    distinct = set(stations)
    if explicit is not None:
        seen: set = set()
        for i in range(n):
            key = (stations[i], int(explicit[i]), names[i])
            if key in seen:
                raise InputError(f"point {names[i]!r} appears twice in round {key[1]}", context=where(i),
                                 hint="each point may appear once per round and station")
            seen.add(key)
            out[i] = explicit[i] + offsets.get(stations[i], 0)
    elif len(distinct) == 1 and (len(set(names)) if distinct_names is None else distinct_names) == n:
        # the common case: one round
        out[:] = 1 + offsets.get(stations[0], 0) if n else 0
    else:
        count: dict = {}
        for i in range(n):
            key = (stations[i], names[i])
            c = count.get(key, 0) + 1
            count[key] = c
            out[i] = c + offsets.get(stations[i], 0)
    for st in distinct:
        mask = slice(None) if len(distinct) == 1 else np.fromiter((s == st for s in stations), bool, count=n)
        offsets[st] = max(offsets.get(st, 0), int(out[mask].max()))
    return out


def build_result(fmt: str, units: str, reason: str, parts, warnings=(), frame: str = "") -> ImportResult:
    """Concatenate ``parts`` = [(SourceFile, Table, where)] into one :class:`ImportResult`."""
    offsets: dict[str, int] = {}
    rounds, files, tables = [], [], []
    # one file (the usual case): its distinct names are the result's, counted once for both
    count = None
    if len(parts) == 1:
        table = parts[0][1]
        count = table.distinct_names if table.distinct_names is not None else len(set(table.names))
    for f, table, where in parts:
        rounds.append(assign_rounds(table.names, table.stations, table.rounds, offsets, where, count))
        files.append(f)
        tables.append(table)
    any_sigma = any(t.sigma is not None for t in tables)
    sig = None
    if any_sigma:
        sig = [t.sigma if t.sigma is not None else np.full((len(t.names), 3), np.nan) for t in tables]
        sig = sig[0] if len(sig) == 1 else np.concatenate(sig)
    names: list[str] = []
    stations: list[str] = []
    for t in tables:
        names.extend(t.names)
        stations.extend(t.stations)
    def cat(arrs, shape, dtype=float):  # one file (the usual case): its arrays, not copies
        if len(arrs) == 1:
            return np.asarray(arrs[0]).astype(dtype, copy=False)
        return np.concatenate(arrs).astype(dtype, copy=False) if arrs else np.zeros(shape, dtype)
    result = ImportResult(
        format=fmt, units=units, reason=reason, files=tuple(files), names=tuple(names),
        xyz=cat([t.xyz for t in tables], (0, 3)), sigma=sig, stations=tuple(stations),
        rounds=cat(rounds, (0,), np.int64),
        lines=cat([t.lines for t in tables], (0,), np.int64),
        file_index=cat([np.full(len(t.names), k, dtype=np.int64) for k, t in enumerate(tables)], (0,), np.int64),
        warnings=tuple(warnings), frame=frame, tables=tuple(tables))
    if count is not None:
        result.__dict__["point_count"] = count  # the cached_property's value, already known
    return result


def with_warnings(result: ImportResult, warnings: tuple[str, ...]) -> ImportResult:
    """``result`` with ``warnings``, keeping the counts already made (names and stations are
    the same objects)."""
    out = replace(result, warnings=warnings)
    out.__dict__.update({k: v for k, v in result.__dict__.items() if k in ("point_count", "_station_names")})
    return out
