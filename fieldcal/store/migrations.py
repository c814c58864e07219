"""Schema of the campaign store and its migrations.

Every table is STRICT and append-only: BEFORE UPDATE / BEFORE DELETE triggers abort, and
(from version 2) a BEFORE INSERT trigger refuses a row whose key exists, so no REPLACE
conflict resolution can delete one (docs/records.md). A
correction is a new row (``supersessions``, a newer ``fields`` or ``meta`` row). Floats sit
in ``ANY`` columns constrained to ``typeof() = 'real'``: they are stored as 8-byte REAL,
but without REAL affinity, which would write -0.0 as the integer 0 and lose its sign.

``migrate(conn)`` runs inside the caller's BEGIN IMMEDIATE transaction and brings the
database to ``LATEST``; the versions applied are rows of ``schema_version``.
"""

from __future__ import annotations

import os
import sqlite3
import threading

from fieldcal.errors import IntegrityError, StoreError

APPLICATION_ID = 0x46434C44  # 'FCLD' in the database header marks a fieldcal store


def _real(col: str, null: bool = False) -> str:
    if null:
        return f"{col} ANY CHECK ({col} IS NULL OR typeof({col}) = 'real')"
    return f"{col} ANY NOT NULL CHECK (typeof({col}) = 'real')"


APPEND_ONLY = ("schema_version", "meta", "raw_files", "imports", "observations", "levels",
               "step_runs", "fields", "field_points", "supersessions", "audit")


def _append_only(table: str) -> list[str]:
    return [
        f"CREATE TRIGGER {table}_no_{verb.lower()} BEFORE {verb} ON {table} BEGIN "
        f"SELECT RAISE(ABORT, 'fieldcal store is append-only: {table} rows cannot be "
        f"{verb.lower()}d'); END"
        for verb in ("UPDATE", "DELETE")
    ]


V1 = [
    """CREATE TABLE schema_version (version INTEGER PRIMARY KEY, applied_at TEXT NOT NULL,
         tool_version TEXT NOT NULL) STRICT""",
    """CREATE TABLE meta (id INTEGER PRIMARY KEY, key TEXT NOT NULL, value TEXT NOT NULL,
         actor TEXT NOT NULL, created_at TEXT NOT NULL) STRICT""",
    "CREATE INDEX meta_key ON meta (key, id)",
    """CREATE TABLE raw_files (sha256 TEXT PRIMARY KEY CHECK (length(sha256) = 64),
         filename TEXT NOT NULL, size INTEGER NOT NULL, data BLOB NOT NULL,
         created_at TEXT NOT NULL, CHECK (length(data) = size)) STRICT""",
    """CREATE TABLE imports (id INTEGER PRIMARY KEY, procedure TEXT NOT NULL,
         station TEXT NOT NULL, round INTEGER,
         raw_sha256 TEXT NOT NULL REFERENCES raw_files (sha256),
         fmt TEXT NOT NULL, units TEXT NOT NULL, actor TEXT NOT NULL,
         tool_version TEXT NOT NULL, created_at TEXT NOT NULL) STRICT""",
    "CREATE INDEX imports_proc_station ON imports (procedure, station)",
    f"""CREATE TABLE observations (id INTEGER PRIMARY KEY,
         import_id INTEGER NOT NULL REFERENCES imports (id), point TEXT NOT NULL,
         round INTEGER NOT NULL, {_real('x')}, {_real('y')}, {_real('z')},
         {_real('sx', True)}, {_real('sy', True)}, {_real('sz', True)},
         line INTEGER NOT NULL, col INTEGER, text TEXT NOT NULL, time TEXT, comment TEXT,
         CHECK ((sx IS NULL) = (sy IS NULL) AND (sy IS NULL) = (sz IS NULL))) STRICT""",
    "CREATE INDEX observations_import ON observations (import_id)",
    f"""CREATE TABLE levels (id INTEGER PRIMARY KEY, procedure TEXT NOT NULL,
         station TEXT NOT NULL, {_real('ux')}, {_real('uy')}, {_real('uz')},
         source TEXT NOT NULL, actor TEXT NOT NULL, created_at TEXT NOT NULL) STRICT""",
    "CREATE INDEX levels_proc_station ON levels (procedure, station, id)",
    """CREATE TABLE step_runs (id INTEGER PRIMARY KEY, procedure TEXT NOT NULL,
         step_id TEXT NOT NULL,
         outcome TEXT NOT NULL CHECK (outcome IN ('pass', 'warn', 'fail', 'error')),
         message TEXT NOT NULL, inputs_digest TEXT NOT NULL, result TEXT NOT NULL,
         actor TEXT NOT NULL, tool_version TEXT NOT NULL, created_at TEXT NOT NULL) STRICT""",
    "CREATE INDEX step_runs_proc_step ON step_runs (procedure, step_id, id)",
    """CREATE TABLE fields (id INTEGER PRIMARY KEY, name TEXT NOT NULL,
         step_run_id INTEGER NOT NULL REFERENCES step_runs (id), provenance TEXT NOT NULL,
         tool_version TEXT NOT NULL, created_at TEXT NOT NULL) STRICT""",
    "CREATE INDEX fields_name ON fields (name, id)",
    f"""CREATE TABLE field_points (field_id INTEGER NOT NULL REFERENCES fields (id),
         pos INTEGER NOT NULL, point TEXT NOT NULL, k INTEGER NOT NULL, {_real('value')},
         PRIMARY KEY (field_id, pos, k)) STRICT""",
    """CREATE TABLE supersessions (id INTEGER PRIMARY KEY,
         import_id INTEGER UNIQUE REFERENCES imports (id),
         step_run_id INTEGER UNIQUE REFERENCES step_runs (id),
         reason TEXT NOT NULL CHECK (reason <> ''), actor TEXT NOT NULL,
         created_at TEXT NOT NULL,
         CHECK ((import_id IS NULL) <> (step_run_id IS NULL))) STRICT""",
    """CREATE TABLE audit (seq INTEGER PRIMARY KEY, prev_hash TEXT NOT NULL,
         created_at TEXT NOT NULL, actor TEXT NOT NULL, action TEXT NOT NULL,
         detail TEXT NOT NULL, hash TEXT NOT NULL UNIQUE) STRICT""",
    f"PRAGMA application_id = {APPLICATION_ID}",
] + [stmt for table in APPEND_ONLY for stmt in _append_only(table)]

# The unique keys of each table. ``INSERT OR REPLACE`` (or a REPLACE conflict clause) on
# one of them would delete the existing row without firing its BEFORE DELETE trigger, so a
# BEFORE INSERT trigger refuses any new row whose key is already taken: it fires before
# the conflict is resolved, whatever the statement's conflict clause (docs/records.md).
UNIQUE_KEYS: dict[str, tuple[tuple[str, ...], ...]] = {
    "schema_version": (("version",),), "meta": (("id",),), "raw_files": (("sha256",),),
    "imports": (("id",),), "observations": (("id",),), "levels": (("id",),),
    "step_runs": (("id",),), "fields": (("id",),), "field_points": (("field_id", "pos", "k"),),
    "supersessions": (("id",), ("import_id",), ("step_run_id",)),
    "audit": (("seq",), ("hash",)),
}


def _no_replace(table: str) -> str:
    cond = " OR ".join("(" + " AND ".join(f"{c} = NEW.{c}" for c in key) + ")"
                       for key in UNIQUE_KEYS[table])
    return (f"CREATE TRIGGER {table}_no_replace BEFORE INSERT ON {table} "
            f"WHEN EXISTS (SELECT 1 FROM {table} WHERE {cond}) BEGIN "
            f"SELECT RAISE(ABORT, 'fieldcal store is append-only: a {table} row with this key "
            "exists and is never replaced'); END")


V2 = [_no_replace(t) for t in APPEND_ONLY]

# version -> statements. Add a new version at the end; never edit an applied one.
MIGRATIONS: dict[int, list[str]] = {1: V1, 2: V2}
LATEST = max(MIGRATIONS)
_SCHEMAS: dict[int, dict[tuple[str, str], str | None]] = {}


def expected_schema(version: int) -> dict[tuple[str, str], str | None]:
    """(type, name) -> SQL of every table, index and trigger a store of ``version`` has,
    as SQLite keeps them in sqlite_master (built once on an in-memory database)."""
    if version not in _SCHEMAS:
        mem = sqlite3.connect(":memory:", isolation_level=None)
        try:
            for v in range(1, version + 1):
                for stmt in MIGRATIONS[v]:
                    mem.execute(stmt)
            _SCHEMAS[version] = schema_of(mem)
        finally:
            mem.close()
    return _SCHEMAS[version]


def schema_of(conn: sqlite3.Connection) -> dict[tuple[str, str], str | None]:
    return {(t, n): sql for t, n, sql in conn.execute(
        "SELECT type, name, sql FROM sqlite_master WHERE name NOT LIKE 'sqlite_%'")}


def schema_problems(conn: sqlite3.Connection, version: int) -> list[str]:
    """Every table, index or trigger that is missing, altered (its SQL, so a trigger replaced
    by a same-named no-op shows) or added, against the schema of ``version``."""
    if version not in MIGRATIONS:
        return []
    want, have = expected_schema(version), schema_of(conn)
    out = []
    for (typ, name), sql in sorted(want.items()):
        if (typ, name) not in have:
            out.append(f"schema: {typ} {name} is missing (the store was tampered with)")
        elif have[(typ, name)] != sql:
            out.append(f"schema: {typ} {name} differs from the expected SQL (the store was "
                       "tampered with)")
    for typ, name in sorted(have.keys() - want.keys()):
        out.append(f"schema: unexpected {typ} {name} (not created by fieldcal)")
    if conn.execute("PRAGMA application_id").fetchone()[0] != APPLICATION_ID:
        out.append("schema: the application id is not fieldcal's")
    return out


def current_version(conn: sqlite3.Connection) -> int:
    """Schema version of the database (0 for an empty file)."""
    has = conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND "
                       "name = 'schema_version'").fetchone()
    if not has:
        return 0
    return conn.execute("SELECT coalesce(max(version), 0) FROM schema_version").fetchone()[0]


def check_header(conn: sqlite3.Connection) -> int:
    """The schema version of an existing database (0: no tables at all); StoreError when it
    is another program's database or newer than this fieldcal."""
    version = current_version(conn)
    if version == 0:
        if conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]:
            if conn.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID:
                raise IntegrityError("the store is damaged: its schema_version table is gone",
                                     hint="restore it from a backup")
            raise StoreError("the database is not a fieldcal campaign store",
                             hint="open the fieldcal.db of a campaign folder")
    elif conn.execute("PRAGMA application_id").fetchone()[0] != APPLICATION_ID:
        raise StoreError("the database is not a fieldcal campaign store (application id)")
    if version > LATEST:
        raise StoreError(f"the store has schema version {version}, this fieldcal knows up "
                         f"to {LATEST}", hint="upgrade fieldcal to open this campaign")
    return version


def migrate(conn: sqlite3.Connection, now: str, tool_version: str) -> list[int]:
    """Apply the missing versions inside the caller's transaction; return them."""
    version = check_header(conn)
    applied = []
    for v in range(version + 1, LATEST + 1):
        for stmt in MIGRATIONS[v]:
            conn.execute(stmt)
        conn.execute("INSERT INTO schema_version VALUES (?, ?, ?)", (v, now, tool_version))
        applied.append(v)
    return applied


_TEMPLATE: dict[int, sqlite3.Connection] = {}  # process id -> its template (never used across a fork)
_TEMPLATE_LOCK = threading.Lock()
_INHERITED: list[sqlite3.Connection] = []  # a forked child's copies of its parent's: kept, never used


def _after_fork_in_child() -> None:
    """A forked worker gets a lock of its own (the parent's may have been held by another of its
    threads at the fork) and leaves the parent's template alone: SQLite says a connection must
    not be used, or closed, across a fork; the child builds its own on first use."""
    global _TEMPLATE_LOCK
    _TEMPLATE_LOCK = threading.Lock()
    _INHERITED.extend(_TEMPLATE.values())
    _TEMPLATE.clear()


os.register_at_fork(after_in_child=_after_fork_in_child)


def copy_schema(target: sqlite3.Connection) -> None:
    """Copy into the empty database ``target`` (SQLite's backup API) an in-memory database
    holding every version's statements and no rows, built once per process: with the rows
    of :func:`created`, the same schema (sqlite_master SQL, application id) as running
    migrate() on an empty file, without parsing some fifty statements again for every
    campaign (docs/performance.md)."""
    with _TEMPLATE_LOCK:  # one copy at a time, from whichever thread
        mem = _TEMPLATE.get(os.getpid())
        if mem is None:
            mem = sqlite3.connect(":memory:", isolation_level=None, check_same_thread=False)
            for v in range(1, LATEST + 1):
                for stmt in MIGRATIONS[v]:
                    mem.execute(stmt)
            _TEMPLATE[os.getpid()] = mem
        mem.backup(target)


def created(conn: sqlite3.Connection, now: str, tool_version: str) -> list[int]:
    """In a database :func:`copy_schema` just filled, inside the caller's transaction: the
    schema_version rows migrate() writes on an empty database; returns the versions."""
    if current_version(conn) != 0 or schema_of(conn) != expected_schema(LATEST):
        raise StoreError("the new store's schema was not copied whole")
    applied = list(range(1, LATEST + 1))
    for v in applied:
        conn.execute("INSERT INTO schema_version VALUES (?, ?, ?)", (v, now, tool_version))
    return applied
