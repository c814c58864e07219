"""Schema of the campaign store and its migrations.

Every table is STRICT and append-only: BEFORE UPDATE / BEFORE DELETE triggers abort. A
correction is a new row (``supersessions``, a newer ``fields`` or ``meta`` row). Floats sit
in ``ANY`` columns constrained to ``typeof() = 'real'``: they are stored as 8-byte REAL,
but without REAL affinity, which would write -0.0 as the integer 0 and lose its sign.

``migrate(conn)`` runs inside the caller's BEGIN IMMEDIATE transaction and brings the
database to ``LATEST``; the versions applied are rows of ``schema_version``.
"""

from __future__ import annotations

import sqlite3

from fieldcal.errors import StoreError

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

# version -> statements. Add a new version at the end; never edit an applied one.
MIGRATIONS: dict[int, list[str]] = {1: V1}
LATEST = max(MIGRATIONS)


def expected_triggers() -> set[str]:
    """Names of the append-only triggers a healthy store has."""
    return {f"{t}_no_{v}" for t in APPEND_ONLY for v in ("update", "delete")}


def current_version(conn: sqlite3.Connection) -> int:
    """Schema version of the database (0 for an empty file)."""
    has = conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND "
                       "name = 'schema_version'").fetchone()
    if not has:
        return 0
    return conn.execute("SELECT coalesce(max(version), 0) FROM schema_version").fetchone()[0]


def migrate(conn: sqlite3.Connection, now: str, tool_version: str) -> list[int]:
    """Apply the missing versions inside the caller's transaction; return them."""
    version = current_version(conn)
    if version == 0:
        if conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]:
            raise StoreError("the database is not a fieldcal campaign store",
                             hint="open the fieldcal.db of a campaign folder")
    elif conn.execute("PRAGMA application_id").fetchone()[0] != APPLICATION_ID:
        raise StoreError("the database is not a fieldcal campaign store (application id)")
    if version > LATEST:
        raise StoreError(f"the store has schema version {version}, this fieldcal knows up "
                         f"to {LATEST}", hint="upgrade fieldcal to open this campaign")
    applied = []
    for v in range(version + 1, LATEST + 1):
        for stmt in MIGRATIONS[v]:
            conn.execute(stmt)
        conn.execute("INSERT INTO schema_version VALUES (?, ?, ?)", (v, now, tool_version))
        applied.append(v)
    return applied
