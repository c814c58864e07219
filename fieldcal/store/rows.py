"""Rows the campaign store hands back, their readers, input checks, and what each record's audit entry says.

Row objects are frozen dataclasses. The audit ``*_detail`` functions are computed from the
rows as read back from the database, at write time and again by ``Store.verify()``, so a
row altered behind the store's back no longer matches its (hash-chained) audit entry.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
import sqlite3
from dataclasses import dataclass, field
from typing import Any

from fieldcal.errors import IntegrityError, StoreError
from fieldcal.measured import MeasuredPoint
from fieldcal.store.audit import digest, float_key


@dataclass(frozen=True)
class Supersedable:
    """A record a supersession may replace (an import, a step run): the supersessions row's
    id and reason, both None while the record is current."""

    superseded_by: int | None = field(default=None, kw_only=True)
    supersede_reason: str | None = field(default=None, kw_only=True)


@dataclass(frozen=True)
class ImportRow(Supersedable):
    id: int
    procedure: str
    station: str
    round: int | None
    raw_sha256: str
    fmt: str
    units: str
    actor: str
    created_at: str
    tool_version: str


@dataclass(frozen=True, kw_only=True)
class ObservationRow(MeasuredPoint):
    """One measured point as stored (see :class:`~fieldcal.measured.MeasuredPoint`): its row
    and import ids, procedure, and the line, column and text it was read from."""

    id: int
    import_id: int
    procedure: str
    line: int
    column: int | None
    text: str
    time: str | None
    comment: str | None

    @classmethod
    def from_sql(cls, r: tuple) -> ObservationRow:
        """From a row of :func:`read_observations`' query, by name."""
        (id_, import_id, procedure, station, point, rnd, x, y, z, sx, sy, sz,
         line, column, text, time, comment) = r
        return cls(station, point, rnd, x, y, z, None if sx is None else (sx, sy, sz),
                   id=id_, import_id=import_id, procedure=procedure, line=line, column=column,
                   text=text, time=time, comment=comment)


@dataclass(frozen=True)
class LevelRow:
    id: int
    procedure: str
    station: str
    up: tuple[float, float, float]
    source: str
    actor: str
    created_at: str


@dataclass(frozen=True)
class StepRun(Supersedable):
    id: int
    procedure: str
    step_id: str
    outcome: str
    message: str
    inputs_digest: str
    result: dict
    actor: str
    created_at: str
    tool_version: str


@dataclass(frozen=True)
class FieldRow:
    """A published field: point name -> coordinates (mm), with its provenance."""

    id: int
    name: str
    step_run_id: int
    provenance: dict
    points: dict[str, list[float]]
    tool_version: str
    created_at: str


# Readers: SQL rows -> row objects. ``where`` may use the aliases shown in each query.

def filters(include_superseded: bool, **eq: Any) -> tuple[str, tuple]:
    """A WHERE clause: column = value for each value given; current rows only unless asked."""
    conds = [f"{col} = ?" for col, v in eq.items() if v is not None]
    args = tuple(v for v in eq.values() if v is not None)
    if not include_superseded:
        conds.append("s.id IS NULL")
    return ("WHERE " + " AND ".join(conds) if conds else ""), args


def read_imports(c: sqlite3.Connection, where: str, args: tuple) -> list[ImportRow]:
    sql = ("SELECT i.id, i.procedure, i.station, i.round, i.raw_sha256, i.fmt, i.units, "
           "i.actor, i.created_at, i.tool_version, s.id, s.reason FROM imports i "
           f"LEFT JOIN supersessions s ON s.import_id = i.id {where} ORDER BY i.id")
    return [ImportRow(*r[:10], superseded_by=r[10], supersede_reason=r[11]) for r in c.execute(sql, args)]


def read_observations(c: sqlite3.Connection, where: str, args: tuple) -> list[ObservationRow]:
    sql = ("SELECT o.id, o.import_id, i.procedure, i.station, o.point, o.round, o.x, "
           "o.y, o.z, o.sx, o.sy, o.sz, o.line, o.col, o.text, o.time, o.comment "
           "FROM observations o JOIN imports i ON i.id = o.import_id "
           f"LEFT JOIN supersessions s ON s.import_id = i.id {where} ORDER BY o.id")
    return [ObservationRow.from_sql(r) for r in c.execute(sql, args)]


def read_levels(c: sqlite3.Connection, where: str, args: tuple) -> list[LevelRow]:
    sql = ("SELECT id, procedure, station, ux, uy, uz, source, actor, created_at "
           f"FROM levels {where} ORDER BY id")
    return [LevelRow(*r[:3], tuple(r[3:6]), *r[6:]) for r in c.execute(sql, args)]


def read_steps(c: sqlite3.Connection, where: str, args: tuple, decode: bool = True) -> list[StepRun]:
    """``decode=False``: each run's result is its stored JSON text, not decoded."""
    sql = ("SELECT r.id, r.procedure, r.step_id, r.outcome, r.message, r.inputs_digest, "
           "r.result, r.actor, r.created_at, r.tool_version, s.id, s.reason "
           "FROM step_runs r LEFT JOIN supersessions s ON s.step_run_id = r.id "
           f"{where} ORDER BY r.id")
    return [StepRun(*r[:6], json_value(r[6], f"step run {r[0]}", "result") if decode else r[6], *r[7:10],
                    superseded_by=r[10], supersede_reason=r[11]) for r in c.execute(sql, args)]


def read_fields(c: sqlite3.Connection, where: str, args: tuple, provenance: dict | None = None,
                decode: bool = True) -> list[FieldRow]:
    """Field rows; ``provenance`` (field id -> decoded provenance) keeps what was decoded
    before: a field row never changes once written, and its provenance (with the stated
    uncertainty's sensitivities) is tens of kB read by every step that uses the field.
    ``decode=False``: each field's provenance is its stored JSON text, not decoded."""
    out = []
    for r in c.execute("SELECT f.id, f.name, f.step_run_id, f.provenance, f.tool_version, "
                       f"f.created_at FROM fields f {where} ORDER BY f.id", args).fetchall():
        prov = r[3] if not decode else None if provenance is None else provenance.get(r[0])
        if prov is None:
            prov = json_value(r[3], f"field {r[0]}", "provenance")
            if provenance is not None:
                provenance[r[0]] = prov
        out.append(FieldRow(r[0], r[1], r[2], prov, field_points(c, r[0]), r[4], r[5]))
    return out


def field_points(c: sqlite3.Connection, field_id: int) -> dict[str, list[float]]:
    """A field's points (name -> coordinates, mm) in publish order."""
    pts: dict[str, list[float]] = {}
    for p, v in c.execute("SELECT point, value FROM field_points WHERE field_id = ? "
                          "ORDER BY pos, k", (field_id,)):
        pts.setdefault(p, []).append(v)
    return pts


def current_field(c: sqlite3.Connection, name: str, columns: str = "f.id") -> tuple | None:
    """``columns`` of the current publish of a field (as Store.field_row), or None."""
    return c.execute(f"SELECT {columns} FROM fields f WHERE f.name = ? AND {CURRENT_FIELDS} "
                     "ORDER BY f.id DESC LIMIT 1", (name,)).fetchone()


def json_value(text: Any, what: str, column: str) -> Any:
    """A JSON column decoded; a damaged value is an IntegrityError naming its row."""
    try:
        return json.loads(text)
    except (TypeError, ValueError, RecursionError) as exc:
        raise IntegrityError(f"{what}: its {column} is not valid JSON: the store is damaged "
                             f"or was altered ({type(exc).__name__})",
                             hint="restore fieldcal.db from a backup") from None


# The current publish of each field name: the latest whose step run is not superseded.
CURRENT_FIELDS = ("f.id IN (SELECT max(g.id) FROM fields g WHERE NOT EXISTS (SELECT 1 FROM "
                  "supersessions s WHERE s.step_run_id = g.step_run_id) GROUP BY g.name)")


def finite(values: Any, what: str, n: int | None = None) -> list[float]:
    """Numbers for a REAL column: finite (SQLite would turn NaN into NULL)."""
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise StoreError(f"{what}: expected a list of numbers, got {values!r}")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            raise StoreError(f"{what}: expected a finite number, got {v!r}")
        out.append(float(v))
    if n is not None and len(out) != n:
        raise StoreError(f"{what}: expected {n} numbers, got {len(out)}")
    return out


def _opt(o: dict, key: str, typ: type, what: str) -> Any:
    """An optional str or int (numpy integers accepted, stored as int)."""
    v = o.get(key)
    if v is None:
        return None
    if typ is int and isinstance(v, numbers.Integral) and not isinstance(v, bool):
        return int(v)
    if typ is str and isinstance(v, str):
        return v
    raise StoreError(f"{what}: '{key}' must be {typ.__name__} or None, got {v!r}")


def observation_params(i: int, o: dict) -> tuple:
    """SQL parameters of one observation dict (see Store.add_import); checks its types."""
    what = f"observation {i}"
    if not isinstance(o, dict):
        raise StoreError(f"{what}: expected a dict, got {type(o).__name__}")
    for key in ("point", "round", "x", "y", "z", "line", "text"):
        if key not in o:
            raise StoreError(f"{what}: missing '{key}'")
    point, rnd, line, text = o["point"], o["round"], o["line"], o["text"]
    if not isinstance(point, str) or not point:
        raise StoreError(f"{what}: 'point' must be a non-empty str, got {point!r}")
    rnd, line = (_opt(o, k, int, what) for k in ("round", "line"))
    if rnd is None or line is None:
        raise StoreError(f"{what}: 'round' and 'line' must be ints")
    if not isinstance(text, str):
        raise StoreError(f"{what}: 'text' must be a str, got {text!r}")
    xyz = finite([o["x"], o["y"], o["z"]], f"{what} ({point}) x, y, z")
    sigma = o.get("sigma")
    s = [None] * 3 if sigma is None else finite(sigma, f"{what} ({point}) sigma", 3)
    return (point, rnd, *xyz, *s, line, _opt(o, "column", int, what), text,
            _opt(o, "time", str, what), _opt(o, "comment", str, what))


COLUMNS = ("point", "round", "x", "y", "z", "sx", "sy", "sz", "line", "column", "text", "time",
           "comment")  # the SQL parameters of an observation, in order


def observation_columns(cols: dict) -> list[list]:
    """The SQL parameter columns of an import given as columns (see Store.add_import):
    ``cols[k]`` a list per name in COLUMNS, all of one length; ``sx, sy, sz`` None where no
    sigma was given (all three or none), ``column, time, comment`` None where unknown.

    The same checks as observation_params, made in bulk: the common case (str names, int
    rounds and lines, Python floats, all finite) is tested a column at a time; a column that
    is not is checked row by row, for the message naming the first bad observation."""
    missing = [k for k in COLUMNS if k not in cols]
    if missing:
        raise StoreError(f"observation columns: missing {', '.join(missing)}")
    out = [list(cols[k]) for k in COLUMNS]
    n = len(out[0])
    if any(len(c) != n for c in out):
        raise StoreError("observation columns: not all of one length")
    point, rnd, x, y, z, sx, sy, sz, line, column, text, time, comment = out
    sig_none = [v is None for v in sx]
    if [v is None for v in sy] != sig_none or [v is None for v in sz] != sig_none:
        raise StoreError("observation columns: sigma given for some axes only")
    ok = (all(type(v) is str and v for v in point) and all(type(v) is int for v in rnd)
          and all(type(v) is int for v in line) and all(type(v) is str for v in text)
          and all(type(v) is float for v in (*x, *y, *z)) and all(map(math.isfinite, (*x, *y, *z)))
          and all(v is None or (type(v) is int) for v in column)
          and all(v is None or type(v) is str for v in (*time, *comment))
          and all(v is None or (type(v) is float and math.isfinite(v)) for v in (*sx, *sy, *sz)))
    if ok:
        return out
    rows = [observation_params(i, {"point": point[i], "round": rnd[i], "x": x[i], "y": y[i], "z": z[i],
                                   "sigma": None if sig_none[i] else [sx[i], sy[i], sz[i]],
                                   "line": line[i], "column": column[i], "text": text[i],
                                   "time": time[i], "comment": comment[i]}) for i in range(n)]
    return [list(c) for c in zip(*rows)] if rows else [[] for _ in COLUMNS]


# What the audit entry of each kind of record says. Computed from the row objects the
# store reads back, at write time and again by verify(), so both must agree exactly.

# an import's observations as the SQL gives them back, in id order (the digest's rows)
OBSERVATION_SQL = ("SELECT id, point, round, x, y, z, sx, sy, sz, line, col, text, time, comment "
                   "FROM observations WHERE import_id = ? ORDER BY id")


def observation_digest_rows(tuples) -> list[list]:
    """The rows an import's ``observations_sha256`` covers, from OBSERVATION_SQL's tuples:
    the same as import_detail's from ObservationRow objects (the writer uses this one, so
    that no per-row object is built; verify() uses both and they must agree)."""
    return [[i, p, r, x.hex(), y.hex(), z.hex(), None if sx is None else [sx.hex(), sy.hex(), sz.hex()],
             ln, col, text, t, com]
            for i, p, r, x, y, z, sx, sy, sz, ln, col, text, t, com in tuples]


def import_detail(imp: Any, observations: list[Any], rows: list | None = None) -> dict:
    """``rows``: observation_digest_rows of the import, when read as tuples instead."""
    if rows is None:
        rows = [[o.id, o.point, o.round, float_key(o.x), float_key(o.y), float_key(o.z),
                 None if o.sigma is None else [float_key(s) for s in o.sigma],
                 o.line, o.column, o.text, o.time, o.comment] for o in observations]
    return {"import_id": imp.id, "procedure": imp.procedure, "station": imp.station,
            "round": imp.round, "raw_sha256": imp.raw_sha256, "fmt": imp.fmt,
            "units": imp.units, "tool_version": imp.tool_version,
            "created_at": imp.created_at, "n_observations": len(rows),
            "observations_sha256": digest(rows)}


def step_detail(run: Any, result_sha256: str | None = None) -> dict:
    """A step run's audit detail; ``result_sha256`` when already known (text_digest)."""
    return {"step_run_id": run.id, "procedure": run.procedure, "step_id": run.step_id,
            "outcome": run.outcome, "message": run.message,
            "inputs_digest": run.inputs_digest,
            "result_sha256": digest(run.result) if result_sha256 is None else result_sha256,
            "tool_version": run.tool_version, "created_at": run.created_at}


def field_detail(f: Any, provenance_sha256: str | None = None) -> dict:
    """A field's audit detail; ``provenance_sha256`` when already known (text_digest)."""
    points = [[p, [float_key(v) for v in vals]] for p, vals in f.points.items()]
    return {"field_id": f.id, "name": f.name, "step_run_id": f.step_run_id,
            "provenance_sha256": digest(f.provenance) if provenance_sha256 is None else provenance_sha256,
            "n_points": len(points), "points_sha256": digest(points), "tool_version": f.tool_version,
            "created_at": f.created_at}


def text_digest(text: Any, expected: str | None, what: str, column: str) -> str:
    """``digest(json_value(text))`` of a stored JSON column, without decoding it when the
    text is itself the canonical JSON its audit entry hashed (``expected``).

    Exact: the store writes canonical JSON; when sha256(text) equals the digest the entry
    recorded, the text *is* that canonical JSON, and decoding it (string keys, shortest
    repr floats) and encoding it again gives the same text, so the full computation would
    give the same digest. Any other text (altered, or valid but not canonical) is decoded
    and digested as before, and damaged JSON is reported as before (docs/performance.md).
    """
    if isinstance(text, str) and expected is not None:
        h = hashlib.sha256(text.encode("utf-8")).hexdigest()
        if h == expected:
            return h
    return digest(json_value(text, what, column))


def _raw_step(r: tuple) -> StepRun:
    """A step run row read without decoding its result (result None; see text_digest)."""
    return StepRun(*r[:6], None, *r[7:10])


def step_details(c: sqlite3.Connection, expected: dict) -> dict:
    """Every step run's (audit detail, actor) for Store.verify(); ``expected``: step run id
    -> the result_sha256 its audit entry recorded."""
    out = {}
    for r in c.execute("SELECT id, procedure, step_id, outcome, message, inputs_digest, result, actor, "
                       "created_at, tool_version FROM step_runs ORDER BY id"):
        run = _raw_step(r)
        sha = text_digest(r[6], expected.get(r[0]), f"step run {r[0]}", "result")
        out[run.id] = (step_detail(run, sha), run.actor)
    return out


def field_details(c: sqlite3.Connection, expected: dict) -> dict:
    """Every field's (audit detail, None) for Store.verify(); ``expected``: field id -> the
    provenance_sha256 its audit entry recorded."""
    out = {}
    for r in c.execute("SELECT f.id, f.name, f.step_run_id, f.provenance, f.tool_version, "
                       "f.created_at FROM fields f ORDER BY f.id").fetchall():
        pts: dict[str, list[float]] = {}
        for p, v in c.execute("SELECT point, value FROM field_points WHERE field_id = ? "
                              "ORDER BY pos, k", (r[0],)):
            pts.setdefault(p, []).append(v)
        f = FieldRow(r[0], r[1], r[2], {}, pts, r[4], r[5])
        sha = text_digest(r[3], expected.get(r[0]), f"field {r[0]}", "provenance")
        out[f.id] = (field_detail(f, sha), None)
    return out


def level_detail(lv: Any) -> dict:
    return {"level_id": lv.id, "procedure": lv.procedure, "station": lv.station,
            "up": [float_key(u) for u in lv.up], "source": lv.source,
            "created_at": lv.created_at}
