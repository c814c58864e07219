"""The connection under a campaign store: opening, pragmas, transactions, audit, backup.

``Connection`` owns one sqlite3 connection (autocommit mode, explicit transactions), used
from one thread. Opening runs ``PRAGMA quick_check``, switches to WAL with
synchronous=FULL and foreign keys on, and migrates the schema. Each write is one
BEGIN IMMEDIATE transaction that appends its own audit entry and is committed before the
call returns. ``Store`` (campaign.py) builds the domain API on top.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Self

from fieldcal import __version__
from fieldcal.errors import IntegrityError, StoreError
from fieldcal.store import audit as au
from fieldcal.store import migrations
from fieldcal.store.audit import AuditEntry

DB_FILENAME = "fieldcal.db"
BUSY_TIMEOUT_S = 10.0
_DB_ERRORS = (sqlite3.Error, UnicodeEncodeError, OverflowError)
STORE_ACTIONS = frozenset({"schema_migrated", "raw_file", "import", "supersede", "level",
                           "step_run", "publish_field", "meta_set"})


class Connection:
    """Base of Store: the sqlite3 connection and its discipline."""

    def __init__(self, conn: sqlite3.Connection, path: Path) -> None:
        self._conn: sqlite3.Connection | None = conn
        self.path = path

    @classmethod
    def open(cls, path: str | os.PathLike, create: bool = False) -> Self:
        """Open (or with ``create=True`` create) the store; quick_check, then migrate."""
        p = Path(path)
        if p.is_dir():
            raise StoreError("expected the store file, got a folder", context=str(p),
                             hint=f"pass {p / DB_FILENAME}")
        if not p.exists() and not create:
            raise StoreError("no campaign store here", context=str(p),
                             hint="check the path, or create the campaign first")
        if not p.parent.is_dir():
            raise StoreError("the folder of the store does not exist", context=str(p))
        try:
            conn = sqlite3.connect(str(p), isolation_level=None, timeout=BUSY_TIMEOUT_S)
        except sqlite3.Error as exc:
            raise StoreError(f"cannot open the store: {exc}", context=str(p)) from exc
        st = cls(conn, p)
        try:
            st._setup()
        except BaseException:
            conn.close()
            raise
        return st

    def _setup(self) -> None:
        c = self._c()
        try:
            c.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            bad = [r[0] for r in c.execute("PRAGMA quick_check")]
            if bad != ["ok"]:
                raise IntegrityError("the store is corrupt (quick_check): " + "; ".join(bad[:5]),
                                     context=str(self.path), hint="restore it from a backup")
            mode = c.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if mode != "wal":
                raise StoreError(f"cannot use WAL journal mode (got {mode})",
                                 context=str(self.path), hint="keep the store on a local disk")
            c.execute("PRAGMA synchronous = FULL")
            c.execute("PRAGMA foreign_keys = ON")
        except sqlite3.Error as exc:
            raise self._err(exc) from exc
        with self._write() as c:
            for v in migrations.migrate(c, au.utc_now(), __version__):
                self._audit_tx(c, "fieldcal", "schema_migrated",
                               {"version": v, "tool_version": __version__})

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _c(self) -> sqlite3.Connection:
        if self._conn is None:
            raise StoreError("the store is closed", context=str(self.path))
        return self._conn

    def _err(self, exc: Exception) -> StoreError:
        text = str(exc)
        if isinstance(exc, (UnicodeEncodeError, OverflowError)):  # lone surrogate, huge int
            return StoreError(f"value cannot be stored: {text}", context=str(self.path))
        if isinstance(exc, sqlite3.DatabaseError) and (
                "malformed" in text or "not a database" in text):
            return IntegrityError(f"the store is corrupt: {text}", context=str(self.path),
                                  hint="restore it from a backup")
        return StoreError(f"store refused the operation: {text}", context=str(self.path))

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One BEGIN IMMEDIATE transaction; committed on success, rolled back otherwise."""
        c = self._c()
        try:
            c.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise self._err(exc) from exc
        try:
            yield c
            c.execute("COMMIT")
        except BaseException as exc:
            if c.in_transaction:
                c.execute("ROLLBACK")
            if isinstance(exc, _DB_ERRORS):
                raise self._err(exc) from exc
            raise

    @contextmanager
    def _read(self) -> Iterator[sqlite3.Connection]:
        """A read snapshot (deferred transaction) so several queries agree."""
        c = self._c()
        try:
            c.execute("BEGIN")
            try:
                yield c
            finally:
                c.execute("COMMIT")
        except _DB_ERRORS as exc:
            raise self._err(exc) from exc

    def _q1(self, sql: str, args: tuple = ()) -> tuple | None:
        try:
            return self._c().execute(sql, args).fetchone()
        except _DB_ERRORS as exc:
            raise self._err(exc) from exc

    def _audit_tx(self, c: sqlite3.Connection, actor: str, action: str, detail: dict) -> str:
        if not isinstance(detail, dict):
            raise StoreError("an audit detail must be a dict")
        row = c.execute("SELECT seq, hash FROM audit ORDER BY seq DESC LIMIT 1").fetchone()
        seq, prev = (row[0] + 1, row[1]) if row else (1, au.GENESIS)
        text = au.canonical_json(detail)
        now = au.utc_now()
        h = au.entry_hash(prev, seq, now, actor, action, json.loads(text))
        c.execute("INSERT INTO audit VALUES (?, ?, ?, ?, ?, ?, ?)",
                  (seq, prev, now, actor, action, text, h))
        return h

    def audit(self, actor: str, action: str, detail: dict) -> str:
        """Append an audit entry (who, what, details); return its hash."""
        if action in STORE_ACTIONS:
            raise StoreError(f"audit action '{action}' is reserved for the store itself")
        with self._write() as c:
            return self._audit_tx(c, actor, action, detail)

    def _audit_entries(self, c: sqlite3.Connection) -> list[AuditEntry]:
        return [AuditEntry(r[0], r[1], r[2], r[3], r[4], json.loads(r[5]), r[6]) for r in
                c.execute("SELECT seq, prev_hash, created_at, actor, action, detail, hash "
                          "FROM audit ORDER BY seq")]

    def audit_entries(self) -> list[AuditEntry]:
        with self._read() as c:
            return self._audit_entries(c)

    def audit_head(self) -> str:
        row = self._q1("SELECT hash FROM audit ORDER BY seq DESC LIMIT 1")
        return au.GENESIS if row is None else row[0]

    def has_audit_hash(self, h: str) -> bool:
        return self._q1("SELECT 1 FROM audit WHERE hash = ?", (h,)) is not None

    def _base_checks(self, c: sqlite3.Connection, entries: list[AuditEntry]) -> list[str]:
        """integrity_check, foreign_key_check, triggers present, blobs vs keys, the chain."""
        out = [f"integrity_check: {r[0]}" for r in c.execute("PRAGMA integrity_check")
               if r[0] != "ok"]
        out += [f"foreign key: {t} row {rowid} refers to a missing {parent} row"
                for t, rowid, parent, _ in c.execute("PRAGMA foreign_key_check")]
        have = {r[0] for r in c.execute("SELECT name FROM sqlite_master WHERE type = 'trigger'")}
        out += [f"append-only trigger {t} is missing (the store was tampered with)"
                for t in sorted(migrations.expected_triggers() - have)]
        version = migrations.current_version(c)
        if version != migrations.LATEST:
            out.append(f"schema version {version}, expected {migrations.LATEST}")
        for sha, size, data in c.execute("SELECT sha256, size, data FROM raw_files"):
            if hashlib.sha256(data).hexdigest() != sha or len(data) != size:
                out.append(f"raw file {sha}: its bytes do not match their SHA-256 (altered)")
        return out + au.check_chain(entries)

    def backup(self, dest_path: str | os.PathLike) -> None:
        """Copy with the sqlite backup API, integrity_check the copy, then rename it in."""
        dest = Path(dest_path)
        if dest.exists() and dest.resolve() == self.path.resolve():
            raise StoreError("cannot back up a store onto itself", context=str(dest))
        if Path(f"{dest}-wal").exists():
            raise StoreError("the backup target is in use (it has a -wal file)", context=str(dest))
        tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
        try:
            d = sqlite3.connect(str(tmp), isolation_level=None)
            try:
                self._c().backup(d)
                d.execute("PRAGMA journal_mode = DELETE")  # a self-contained single file
                bad = [r[0] for r in d.execute("PRAGMA integrity_check")]
            finally:
                d.close()
            if bad != ["ok"]:
                raise IntegrityError("the backup copy failed integrity_check: " + bad[0],
                                     context=str(dest))
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, dest)
            dfd = os.open(dest.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except sqlite3.Error as exc:
            raise self._err(exc) from exc
        except OSError as exc:
            raise StoreError(f"cannot write the backup: {exc}", context=str(dest)) from exc
        finally:
            for p in (tmp, *(Path(f"{tmp}-{x}") for x in ("journal", "wal", "shm"))):
                if p.exists():
                    p.unlink()
