"""The campaign store: the record of truth of a measurement campaign (stdlib sqlite3).

Raw export files (bit-exact BLOBs keyed by SHA-256), imports and their observations with
provenance, station levels, step runs with outcome, published fields with provenance,
campaign properties and the hash-chained audit trail. Every write is committed in its own
BEGIN IMMEDIATE transaction, with its audit entry, before the call returns, so a SIGKILL at
any moment loses no acknowledged record (inside ``write_group()``, when the group ends).
Nothing is updated or deleted (triggers): corrections are superseding rows with a reason.
"""

from __future__ import annotations

import hashlib
import json
from itertools import repeat
from typing import Any

from fieldcal import __version__
from fieldcal.errors import IntegrityError, StoreError
from fieldcal.store import anchors
from fieldcal.store import audit as au
from fieldcal.store import rows as rec
from fieldcal.store.connection import Connection
from fieldcal.store.rows import FieldRow, ImportRow, LevelRow, ObservationRow, StepRun

OUTCOMES = ("pass", "warn", "fail", "error")  # as the CHECK in migrations; the vocabulary is core/tolerance.OUTCOMES


class Store(Connection):
    """A campaign's fieldcal.db: ``with Store.open(path, create=True) as st: ...``."""

    # -- raw files and imports -------------------------------------------------------
    def add_raw_file(self, filename: str, data: bytes, actor: str = "batch") -> str:
        """Keep ``data`` bit-exact; return its SHA-256 (hex). Same bytes: same row."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise StoreError(f"raw file {filename!r}: expected bytes")
        data = bytes(data)
        sha = hashlib.sha256(data).hexdigest()
        with self._write() as c:
            if c.execute("SELECT 1 FROM raw_files WHERE sha256 = ?", (sha,)).fetchone():
                return sha
            now = au.utc_now()
            c.execute("INSERT INTO raw_files VALUES (?, ?, ?, ?, ?)",
                      (sha, str(filename), len(data), data, now))
            self._audit_tx(c, actor, "raw_file", {"sha256": sha, "filename": str(filename),
                                                  "size": len(data), "created_at": now})
        return sha

    def get_raw_file(self, sha256: str) -> bytes:
        row = self._q1("SELECT data FROM raw_files WHERE sha256 = ?", (sha256,))
        if row is None:
            raise StoreError(f"no raw file with SHA-256 {sha256}", context=str(self.path))
        return bytes(row[0])

    def add_import(self, procedure: str, station: str, round: int | None, raw_sha256: str,
                   fmt: str, units: str, observations: list[dict] | dict[str, list],
                   actor: str = "batch") -> int:
        """One transaction: the import, all its observations and its audit entry.

        ``observations``: a list of dicts (rows.observation_params), or a dict of columns
        (rows.observation_columns: one list per name in rows.COLUMNS), which spares a big
        import its per-row objects."""
        if isinstance(observations, dict):
            cols = rec.observation_columns(observations)
        else:
            params = [rec.observation_params(i, o) for i, o in enumerate(observations)]
            cols = [list(c) for c in zip(*params)] if params else [[] for _ in rec.COLUMNS]
        with self._write() as c:
            if not c.execute("SELECT 1 FROM raw_files WHERE sha256 = ?",
                             (raw_sha256,)).fetchone():
                raise StoreError(f"no raw file with SHA-256 {raw_sha256}",
                                 hint="add_raw_file() first")
            cur = c.execute(
                "INSERT INTO imports (procedure, station, round, raw_sha256, fmt, units, "
                "actor, tool_version, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (procedure, station, round, raw_sha256, fmt, units, actor, __version__,
                 au.utc_now()))
            iid = cur.lastrowid
            c.executemany(
                "INSERT INTO observations (import_id, point, round, x, y, z, sx, sy, sz, "
                "line, col, text, time, comment) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, "
                "?, ?, ?)", zip(repeat(iid), *cols))
            imp = rec.read_imports(c, "WHERE i.id = ?", (iid,))[0]
            # the digest is of the rows as read back (as verify() reads them), as tuples
            rows = rec.observation_digest_rows(c.execute(rec.OBSERVATION_SQL, (iid,)))
            self._audit_tx(c, actor, "import", rec.import_detail(imp, [], rows))
        return iid

    def last_round(self, procedure: str, station: str) -> int:
        """The highest round of the station's current observations (0 when none)."""
        with self._read() as c:
            row = c.execute("SELECT max(o.round) FROM observations o JOIN imports i ON i.id = o.import_id "
                            "LEFT JOIN supersessions s ON s.import_id = i.id WHERE i.procedure = ? "
                            "AND i.station = ? AND s.id IS NULL", (procedure, station)).fetchone()
        return int(row[0]) if row and row[0] is not None else 0

    def observed_points(self, procedure: str, station: str) -> list[tuple]:
        """The station's current observations as (round, point, x, y, z, import_id) tuples, in
        store order: what a run reads of them (no per-row objects)."""
        with self._read() as c:
            return c.execute("SELECT o.round, o.point, o.x, o.y, o.z, o.import_id FROM observations o "
                             "JOIN imports i ON i.id = o.import_id LEFT JOIN supersessions s ON "
                             "s.import_id = i.id WHERE i.procedure = ? AND i.station = ? AND s.id IS NULL "
                             "ORDER BY o.id", (procedure, station)).fetchall()

    def imports(self, procedure: str | None = None, station: str | None = None,
                include_superseded: bool = False) -> list[ImportRow]:
        where, args = rec.filters(include_superseded, **{"i.procedure": procedure,
                                                           "i.station": station})
        with self._read() as c:
            return rec.read_imports(c, where, args)

    def observations(self, import_id: int | None = None, procedure: str | None = None,
                     station: str | None = None,
                     include_superseded: bool = False) -> list[ObservationRow]:
        where, args = rec.filters(include_superseded, **{
            "o.import_id": import_id, "i.procedure": procedure, "i.station": station})
        with self._read() as c:
            return rec.read_observations(c, where, args)

    def supersede_import(self, import_id: int, reason: str, actor: str) -> None:
        """Mark an import as replaced/undone: a new supersessions row, never an UPDATE."""
        self._supersede("import_id", "imports", import_id, reason, actor)

    def _supersede(self, col: str, table: str, target: int, reason: str, actor: str) -> None:
        if not isinstance(reason, str) or not reason.strip():
            raise StoreError("a correction needs a reason", hint="say why, e.g. --reason")
        with self._write() as c:
            if not c.execute(f"SELECT 1 FROM {table} WHERE id = ?", (target,)).fetchone():
                raise StoreError(f"no {table[:-1].replace('_', ' ')} with id {target}")
            if c.execute(f"SELECT 1 FROM supersessions WHERE {col} = ?", (target,)).fetchone():
                raise StoreError(f"{table[:-1].replace('_', ' ')} {target} is already "
                                 "superseded")
            now = au.utc_now()
            cur = c.execute(f"INSERT INTO supersessions ({col}, reason, actor, created_at) "
                            "VALUES (?, ?, ?, ?)", (target, reason, actor, now))
            self._audit_tx(c, actor, "supersede", {"supersession_id": cur.lastrowid,
                                                   col: target, "reason": reason,
                                                   "created_at": now})

    # -- levels, step runs, fields, meta ---------------------------------------------
    def add_level(self, procedure: str, station: str, up: list[float], source: str,
                  actor: str = "batch") -> int:
        """Record a station's up direction (unit vector in the station frame)."""
        u = rec.finite(up, f"level of station {station}", 3)
        with self._write() as c:
            cur = c.execute("INSERT INTO levels (procedure, station, ux, uy, uz, source, "
                            "actor, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                            (procedure, station, *u, source, actor, au.utc_now()))
            lv = rec.read_levels(c, "WHERE id = ?", (cur.lastrowid,))[0]
            self._audit_tx(c, actor, "level", rec.level_detail(lv))
        return lv.id

    def levels(self, procedure: str, station: str) -> LevelRow | None:
        """The latest level recorded for the station, or None."""
        with self._read() as c:
            rows = rec.read_levels(c, "WHERE procedure = ? AND station = ?", (procedure, station))
        return rows[-1] if rows else None

    def record_step(self, procedure: str, step_id: str, outcome: str, message: str,
                    inputs_digest: str, result: dict, actor: str = "batch") -> int:
        return self.record_step_text(procedure, step_id, outcome, message, inputs_digest, result, actor)[0]

    def record_step_text(self, procedure: str, step_id: str, outcome: str, message: str,
                         inputs_digest: str, result: dict, actor: str = "batch") -> tuple[int, str, bool]:
        """record_step, also returning the SHA-256 of the result's canonical JSON as stored and
        whether canonical_json(result, ascii_only=True) is that same text (it has nothing to
        escape: ASCII, without DEL, which the ASCII encoder writes as \\u007f)."""
        if outcome not in OUTCOMES:
            raise StoreError(f"step '{step_id}': outcome {outcome!r} is not one of {OUTCOMES}")
        if not isinstance(result, dict):
            raise StoreError(f"step '{step_id}': the result must be a dict")
        text = au.canonical_json(result)
        text_sha = hashlib.sha256(text.encode("utf-8")).hexdigest()
        with self._write() as c:
            cur = c.execute(
                "INSERT INTO step_runs (procedure, step_id, outcome, message, inputs_digest, "
                "result, actor, tool_version, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (procedure, step_id, outcome, message, inputs_digest,
                 text, actor, __version__, au.utc_now()))
            run = rec.read_steps(c, "WHERE r.id = ?", (cur.lastrowid,), decode=False)[0]
            # verify() digests the decoded result; when the text read back is the text written
            # and decoding it gives the same canonical text, that digest is the text's own
            sha = text_sha if run.result == text and au.round_trips(result) else None
            if sha is None:
                run = rec.read_steps(c, "WHERE r.id = ?", (cur.lastrowid,))[0]
            self._audit_tx(c, actor, "step_run", rec.step_detail(run, sha))
        return run.id, text_sha, text.isascii() and "\x7f" not in text

    def step_runs(self, procedure: str | None = None,
                  include_superseded: bool = False) -> list[StepRun]:
        where, args = rec.filters(include_superseded, **{"r.procedure": procedure})
        with self._read() as c:
            return rec.read_steps(c, where, args)

    def latest_step(self, procedure: str, step_id: str) -> StepRun | None:
        """The latest run of the step that is not superseded, or None."""
        with self._read() as c:
            rows = rec.read_steps(c, "WHERE r.procedure = ? AND r.step_id = ? AND s.id IS NULL",
                               (procedure, step_id))
        return rows[-1] if rows else None

    def supersede_step(self, step_run_id: int, reason: str, actor: str) -> None:
        """Retire a step run (for --redo); the fields it published retire with it."""
        self._supersede("step_run_id", "step_runs", step_run_id, reason, actor)

    def publish_field(self, name: str, points: dict[str, list[float]], provenance: dict,
                      step_run_id: int, actor: str = "batch") -> int:
        """Publish a field (point -> coordinates, mm); the newest publish of a name wins."""
        if not isinstance(name, str) or not name:
            raise StoreError(f"a field needs a name, got {name!r}")
        if not isinstance(points, dict) or not isinstance(provenance, dict):
            raise StoreError(f"field '{name}': points and provenance must be dicts")
        rows = []
        for pos, (p, vals) in enumerate(points.items()):
            if not isinstance(p, str) or not p:
                raise StoreError(f"field '{name}': point names must be non-empty str")
            vals = rec.finite(vals, f"field '{name}' point {p}")
            if not vals:
                raise StoreError(f"field '{name}' point {p}: no coordinates")
            rows += [(pos, p, k, v) for k, v in enumerate(vals)]
        prov = au.canonical_json(provenance)
        with self._write() as c:
            run = rec.read_steps(c, "WHERE r.id = ?", (step_run_id,), decode=False)
            if not run or run[0].superseded_by is not None:
                raise StoreError(f"field '{name}': step run {step_run_id} does not exist or "
                                 "is superseded")
            fid = c.execute("INSERT INTO fields (name, step_run_id, provenance, tool_version, "
                            "created_at) VALUES (?, ?, ?, ?, ?)", (name, step_run_id, prov,
                                                                   __version__, au.utc_now())
                            ).lastrowid
            c.executemany("INSERT INTO field_points VALUES (?, ?, ?, ?, ?)",
                          [(fid, *r) for r in rows])
            f = rec.read_fields(c, "WHERE f.id = ?", (fid,), decode=False)[0]
            # as for a step's result: the provenance text's digest when it is the decoded one's
            sha = (hashlib.sha256(prov.encode("utf-8")).hexdigest()
                   if f.provenance == prov and au.round_trips(provenance) else None)
            if sha is None:
                f = rec.read_fields(c, "WHERE f.id = ?", (fid,))[0]
            self._audit_tx(c, actor, "publish_field", rec.field_detail(f, sha))
        return fid

    def field_row(self, name: str) -> FieldRow | None:
        """The current publish of a field (latest, its step run not superseded). Its
        provenance is decoded once per Store and field row (rows are never rewritten;
        Store.verify reads the table itself): treat it as read-only."""
        cache = self.__dict__.setdefault("_provenance", {})
        with self._read() as c:
            rows = rec.read_fields(c, f"WHERE f.name = ? AND {rec.CURRENT_FIELDS}", (name,), cache)
        return rows[-1] if rows else None

    def field_history(self, name: str) -> list[FieldRow]:
        with self._read() as c:
            return rec.read_fields(c, "WHERE f.name = ?", (name,))

    def field(self, name: str) -> dict[str, list[float]] | None:
        """The current publish's points (its provenance is not decoded: it can be big)."""
        with self._read() as c:
            row = rec.current_field(c, name)
            return None if row is None else rec.field_points(c, row[0])

    def field_provenance(self, name: str) -> dict | None:
        """The current publish's provenance (its points are not read), decoded once per Store
        and field row as in field_row: treat it as read-only."""
        cache = self.__dict__.setdefault("_provenance", {})
        with self._read() as c:
            row = rec.current_field(c, name)
            if row is None:
                return None
            if row[0] not in cache:
                text = c.execute("SELECT provenance FROM fields WHERE id = ?", row).fetchone()[0]
                cache[row[0]] = rec.json_value(text, f"field {row[0]}", "provenance")
        return cache[row[0]]

    def fields(self) -> dict[str, dict[str, list[float]]]:
        """The current publish of every field: name -> points (their provenance, tens of kB
        each, is not decoded: field_provenance reads it)."""
        with self._read() as c:
            return {r.name: r.points for r in rec.read_fields(c, f"WHERE {rec.CURRENT_FIELDS}", (),
                                                               decode=False)}

    def meta_set(self, key: str, value: Any, actor: str = "batch") -> None:
        """Set a campaign property (JSON-able value); a new row, the latest wins."""
        text = au.canonical_json(value)
        with self._write() as c:
            now = au.utc_now()
            mid = c.execute("INSERT INTO meta (key, value, actor, created_at) VALUES "
                            "(?, ?, ?, ?)", (key, text, actor, now)).lastrowid
            self._audit_tx(c, actor, "meta_set", {"meta_id": mid, "key": key,
                                                  "value": json.loads(text), "created_at": now})

    def meta_get(self, key: str, default: Any = None) -> Any:
        row = self._q1("SELECT id, value FROM meta WHERE key = ? ORDER BY id DESC LIMIT 1",
                       (key,))
        return default if row is None else rec.json_value(row[1], f"meta {row[0]} ({key})",
                                                           "value")

    def verify(self) -> list[str]:
        """Every problem found, [] when sound: integrity_check, foreign keys, the schema
        (tables, indexes and triggers, by their SQL), raw blobs re-hashed, the audit chain and
        its anchors (head file, checkpoints), and every record, every column, against its
        audit entry. Damage that cannot even be read is one problem, never an exception."""
        return self._verified()[0]

    def _verified(self) -> tuple[list[str], list[au.AuditEntry]]:
        """verify()'s problems, and the audit entries it read (in its read snapshot)."""
        try:
            with self._read() as c:
                entries = self._audit_entries(c)
                return self._base_checks(c, entries) + self._record_checks(c, entries), entries
        except StoreError as exc:
            return [str(exc)], []
        except (ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError,
                RecursionError) as exc:  # bit flips that pass quick_check
            return [f"the store cannot be read: {type(exc).__name__}: {exc} (it is damaged; "
                    "restore it from a backup)"], []

    def require_intact(self) -> list[au.AuditEntry]:
        """Raise IntegrityError (exit 1) naming what is altered unless verify() is clean:
        run, report, sign and verify --campaign call it before relying on the store.
        Returns the audit entries it checked (inside a snapshot(): the trail as of it, as
        audit_entries() would read it again)."""
        problems, entries = self._verified()
        if problems:
            more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
            raise IntegrityError("the store was altered or damaged: " + "; ".join(problems[:3])
                                 + more, context=str(self.path),
                                 hint="fieldcal campaign verify lists every problem; restore "
                                      "fieldcal.db from a backup")
        return entries

    def accept_history(self, actor: str, reason: str) -> dict:
        """After an older copy of the store was restored on purpose: record that the lost
        entries are accepted (who, why, what the anchors said), then retire the head file and
        the checkpoints that name entries the store no longer holds (docs/records.md).
        Refused while the store has any other problem."""
        if not isinstance(reason, str) or not reason.strip():
            raise StoreError("accepting lost history needs a reason", hint="say why, e.g. --reason")
        problems = self.verify()
        lost = [p for p in problems if p.startswith(("head file:", "checkpoints:"))]
        other = [p for p in problems if p not in lost]
        if other:
            raise IntegrityError("the store has problems besides its anchors: " + "; ".join(other[:3]),
                                 context=str(self.path), hint="fieldcal campaign verify lists them")
        if not lost:
            return {}
        with self._read() as c:
            held = {e.hash for e in self._audit_entries(c)}
        detail = {"reason": reason, "problems": lost}
        self.audit(actor, "history_accepted", detail)

        with anchors.locked(self.path):
            detail["retired"] = anchors.retire(self.path, lambda rec: rec["statement"]["head"] in held,
                                               au.utc_now())
        self._update_head()
        return detail

    @staticmethod
    def _record_checks(c: Any, entries: list[au.AuditEntry]) -> list[str]:
        def logged(action: str, id_key: str, key: str) -> dict:
            """Record id -> the digest its audit entry states (the big JSON columns are then
            hashed as stored, not decoded: rows.text_digest)."""
            return {e.detail.get(id_key): e.detail.get(key) for e in entries if e.action == action}

        obs: dict[int, list[ObservationRow]] = {}
        for o in rec.read_observations(c, "", ()):
            obs.setdefault(o.import_id, []).append(o)
        raw = {r[0]: ({"sha256": r[0], "filename": r[1], "size": r[2], "created_at": r[3]},
                      None)
               for r in c.execute("SELECT sha256, filename, size, created_at FROM raw_files")}
        sup = {}
        for sid, iid, rid, reason, actor, at in c.execute(
                "SELECT id, import_id, step_run_id, reason, actor, created_at FROM supersessions"):
            key = "import_id" if iid is not None else "step_run_id"
            sup[sid] = ({"supersession_id": sid, key: iid if iid is not None else rid,
                         "reason": reason, "created_at": at}, actor)
        meta = {m: ({"meta_id": m, "key": k, "value": rec.json_value(v, f"meta {m} ({k})",
                                                                      "value"),
                     "created_at": at}, actor)
                for m, k, v, actor, at in c.execute(
                    "SELECT id, key, value, actor, created_at FROM meta")}
        versions = {v: ({"version": v, "tool_version": t, "applied_at": at}, None)
                    for v, t, at in c.execute(
                        "SELECT version, tool_version, applied_at FROM schema_version")}
        checks = [
            ("schema version", versions, "schema_migrated", "version", ("applied_at",)),
            ("raw file", raw, "raw_file", "sha256", ()),
            ("import", {i.id: (rec.import_detail(i, obs.get(i.id, [])), i.actor)
                        for i in rec.read_imports(c, "", ())}, "import", "import_id", ()),
            ("supersession", sup, "supersede", "supersession_id", ("created_at",)),
            ("level", {lv.id: (rec.level_detail(lv), lv.actor)
                       for lv in rec.read_levels(c, "", ())}, "level", "level_id", ()),
            ("step run", rec.step_details(c, logged("step_run", "step_run_id", "result_sha256")),
             "step_run", "step_run_id", ()),
            ("field", rec.field_details(c, logged("publish_field", "field_id", "provenance_sha256")),
             "publish_field", "field_id", ()),
            ("meta", meta, "meta_set", "meta_id", ("created_at",)),
        ]
        return [p for kind, records, action, key, legacy in checks
                for p in au.cross_check(kind, records, entries, action, key, legacy)]
