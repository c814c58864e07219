"""The connection under a campaign store: opening, pragmas, transactions, audit, backup.

``Connection`` owns one sqlite3 connection (autocommit mode, explicit transactions), used
from one thread. Opening runs ``PRAGMA quick_check``, switches to WAL with
synchronous=FULL and foreign keys on, and migrates the schema (read-only opening does none
of that). Each write is one BEGIN IMMEDIATE transaction that appends its own audit entry and
is committed before the call returns (or, inside ``write_group()``, with the group); the
head file beside the store then moves forward (anchors.py). ``Store`` (store.py) builds the
domain API on top. docs/records.md.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import sys
import urllib.parse
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Self

from fieldcal import __version__
from fieldcal.errors import IntegrityError, StoreError
from fieldcal.store import anchors, migrations
from fieldcal.store import audit as au
from fieldcal.store import rows as rec
from fieldcal.store.audit import AuditEntry

DB_FILENAME = "fieldcal.db"
BUSY_TIMEOUT_S = 10.0
_DB_ERRORS = (sqlite3.Error, UnicodeEncodeError, UnicodeDecodeError, OverflowError)
STORE_ACTIONS = frozenset({"schema_migrated", "raw_file", "import", "supersede", "level",
                           "step_run", "publish_field", "meta_set"})


def _fsync(path) -> None:
    """Flush a file's bytes, or a folder's entries (a rename or link in it), to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove_with_sidecars(db) -> None:
    """Remove a temporary database and the journal, WAL and shared-memory files SQLite made
    beside it, those that exist."""
    for q in (Path(db), *(Path(f"{db}-{x}") for x in ("journal", "wal", "shm"))):
        if q.exists():
            q.unlink()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process: alive
        return True
    return True


class Connection:
    """Base of Store: the sqlite3 connection and its discipline."""

    def __init__(self, conn: sqlite3.Connection, path: Path) -> None:
        self._conn: sqlite3.Connection | None = conn
        self.path = path
        self.readonly = False
        self._head_of: Path | None = path  # the store whose head file commits update
        self._new_head: tuple[int, str] | None = None
        self._grouped = False  # inside write_group(): writes share one transaction

    @classmethod
    def open(cls, path: str | os.PathLike, create: bool = False,
             readonly: bool = False) -> Self:
        """Open (or with ``create=True`` create) the store; quick_check, then migrate.

        ``readonly=True`` opens without writing anything (no WAL set-up, no migration, no
        head file), so checks work on a full disk or a read-only copy."""
        p = Path(path)
        if p.is_dir():
            raise StoreError("expected the store file, got a folder", context=str(p),
                             hint=f"pass {p / DB_FILENAME}")
        lost = anchors.lost_history(p)
        if lost:
            raise IntegrityError(lost, context=str(p),
                                 hint="restore fieldcal.db from a backup (never start over "
                                      "in this folder: its records are referenced), then "
                                      "fieldcal campaign accept-history DIR --reason TEXT")
        if not p.exists() and (not create or readonly):
            raise StoreError("no campaign store here", context=str(p),
                             hint="check the path, or create the campaign first")
        if not p.parent.is_dir():
            raise StoreError("the folder of the store does not exist", context=str(p))
        if not p.exists():
            cls._create(p)
        try:
            conn = cls._connect(p, readonly)
        except (sqlite3.Error, UnicodeDecodeError) as exc:
            if isinstance(exc, UnicodeDecodeError) or "malformed" in str(exc) or \
                    "not a database" in str(exc):
                raise IntegrityError(f"the store is corrupt: {exc}", context=str(p),
                                     hint="restore it from a backup") from None
            raise StoreError(f"cannot open the store: {exc}", context=str(p)) from exc
        st = cls(conn, p)
        st.readonly = readonly
        try:
            st._setup()
        except BaseException:
            conn.close()
            raise
        return st

    @staticmethod
    def _connect(p: Path, readonly: bool) -> sqlite3.Connection:
        if not readonly:
            return sqlite3.connect(str(p), isolation_level=None, timeout=BUSY_TIMEOUT_S)
        uri = "file:" + urllib.parse.quote(str(p.resolve()))
        try:
            conn = sqlite3.connect(uri + "?mode=ro", uri=True, isolation_level=None,
                                   timeout=BUSY_TIMEOUT_S)
            conn.execute("SELECT count(*) FROM sqlite_master").fetchone()
            return conn
        except sqlite3.OperationalError:
            wal = Path(f"{p}-wal")
            if wal.exists() and wal.stat().st_size > 0:
                raise
        # no -wal file, or an empty one (as a failed attempt on a full disk leaves): every
        # commit is in the main file, which can be read as immutable (a WAL database needs
        # its -shm file, which a full disk may not let SQLite write)
        return sqlite3.connect(uri + "?mode=ro&immutable=1", uri=True, isolation_level=None)

    @classmethod
    def _create(cls, p: Path) -> None:
        """A new store, complete with its schema, renamed into place: so a ``fieldcal.db``
        that is empty or has no schema was never left by fieldcal (anchors.lost_history)."""
        for old in p.parent.glob(f".{p.name}.*.new*"):  # left by creators killed mid-way
            pid = old.name[len(p.name) + 2:].split(".")[0]
            if pid.isdigit() and not _alive(int(pid)):
                old.unlink(missing_ok=True)
        tmp = p.with_name(f".{p.name}.{os.getpid()}.new")
        try:
            conn = sqlite3.connect(str(tmp), isolation_level=None)
            st = cls(conn, tmp)
            st.readonly = False
            st._head_of = None  # the temp file has no head file; open() writes it
            try:
                migrations.copy_schema(conn)  # the schema, as migrate() makes it
                with st._write() as c:
                    st._migrate(c, fresh=True)
            finally:
                conn.close()
            _fsync(tmp)
            try:
                os.link(tmp, p)  # never replaces a store another process just created
            except FileExistsError:
                pass
            _fsync(p.parent)
        except sqlite3.Error as exc:
            raise StoreError(f"cannot create the store: {exc}", context=str(p)) from exc
        except OSError as exc:
            raise StoreError(f"cannot create the store: {exc}", context=str(p)) from exc
        finally:
            _remove_with_sidecars(tmp)

    def _setup(self) -> None:
        c = self._c()
        try:
            c.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            bad = [r[0] for r in c.execute("PRAGMA quick_check")]
            if bad != ["ok"]:
                raise IntegrityError("the store is corrupt (quick_check): " + "; ".join(bad[:5]),
                                     context=str(self.path), hint="restore it from a backup")
            version = migrations.check_header(c)
            if version == 0:
                raise IntegrityError("the store has no fieldcal schema: the campaign's "
                                     "history is lost (fieldcal never leaves a store without "
                                     "one)", context=str(self.path),
                                     hint="restore fieldcal.db from a backup")
            if self.readonly:
                c.execute("PRAGMA query_only = 1")
                return
            mode = c.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if mode != "wal":
                raise StoreError(f"cannot use WAL journal mode (got {mode})",
                                 context=str(self.path), hint="keep the store on a local disk")
            c.execute("PRAGMA synchronous = FULL")
            c.execute("PRAGMA foreign_keys = ON")
        except StoreError as exc:
            if not exc.context:
                exc.context = str(self.path)
            raise
        except (sqlite3.Error, UnicodeDecodeError) as exc:
            raise self._err(exc) from exc
        if version < migrations.LATEST:
            with self._write() as c:
                self._migrate(c)
        self._update_head()

    def _migrate(self, c: sqlite3.Connection, fresh: bool = False) -> None:
        """Bring the schema to LATEST; ``fresh``: a database migrations.copy_schema() filled
        gets the rows migrate() would write on an empty one."""
        now = au.utc_now()
        for v in (migrations.created if fresh else migrations.migrate)(c, now, __version__):
            self._audit_tx(c, "fieldcal", "schema_migrated",
                           {"version": v, "tool_version": __version__, "applied_at": now})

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
        if isinstance(exc, UnicodeDecodeError):  # text in the file that is not UTF-8: damage
            return IntegrityError(f"the store is corrupt: {text}", context=str(self.path),
                                  hint="restore it from a backup")
        if isinstance(exc, (UnicodeEncodeError, OverflowError)):  # lone surrogate, huge int
            return StoreError(f"value cannot be stored: {text}", context=str(self.path))
        if isinstance(exc, sqlite3.DatabaseError) and (
                "malformed" in text or "not a database" in text or "decode" in text):
            return IntegrityError(f"the store is corrupt: {text}", context=str(self.path),
                                  hint="restore it from a backup")
        return StoreError(f"store refused the operation: {text}", context=str(self.path))

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One BEGIN IMMEDIATE transaction; committed on success, rolled back otherwise.

        Inside ``write_group()`` it is a savepoint of the group's transaction instead: rolled
        back alone when it fails, committed with the group."""
        c = self._c()
        if self.readonly:
            raise StoreError("the store was opened read-only", context=str(self.path))
        if self._grouped:
            yield from self._savepoint(c)
            return
        try:
            c.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise self._err(exc) from exc
        self._new_head = None
        try:
            yield c
            c.execute("COMMIT")
        except BaseException as exc:
            self._new_head = None
            if c.in_transaction:
                c.execute("ROLLBACK")
            if isinstance(exc, _DB_ERRORS):
                raise self._err(exc) from exc
            raise
        if self._new_head is not None:
            self._update_head()

    def _savepoint(self, c: sqlite3.Connection) -> Iterator[sqlite3.Connection]:
        try:
            if not c.in_transaction:  # the group's first write opens its transaction
                c.execute("BEGIN IMMEDIATE")
            c.execute("SAVEPOINT fieldcal_write")
        except sqlite3.Error as exc:
            raise self._err(exc) from exc
        try:
            yield c
            c.execute("RELEASE fieldcal_write")
        except BaseException as exc:
            c.execute("ROLLBACK TO fieldcal_write")
            c.execute("RELEASE fieldcal_write")
            if isinstance(exc, _DB_ERRORS):
                raise self._err(exc) from exc
            raise

    @contextmanager
    def write_group(self) -> Iterator[None]:
        """Commit the writes made inside as one transaction (one sync, one head-file update)
        instead of one each: for work nobody is told about until the group ends (a batch
        step: docs/performance.md). Each write is still all-or-nothing; when the block
        raises, the writes that succeeded are committed before the exception goes on, as
        separate transactions would have been. Nested groups join the outer one."""
        if self._grouped:
            yield
            return
        c = self._c()
        self._grouped = True
        try:
            yield
        finally:
            self._grouped = False
            if c.in_transaction:
                try:
                    c.execute("COMMIT")
                except _DB_ERRORS as exc:
                    self._new_head = None
                    if c.in_transaction:
                        c.execute("ROLLBACK")
                    raise self._err(exc) from exc
                if self._new_head is not None:
                    self._update_head()

    def _update_head(self) -> None:
        """Move the head file forward to the chain's head, after a commit (anchors.py).

        Never backwards, and never away from a head the store no longer holds: that is the
        evidence ``verify`` reports. A failure to write it loses nothing committed, so it
        is a warning, not an error."""
        self._new_head = None
        if self._head_of is None:
            return
        try:
            with anchors.locked(self._head_of):
                row = self._c().execute("SELECT seq, hash, created_at FROM audit ORDER BY seq "
                                        "DESC LIMIT 1").fetchone()
                if row is None:
                    return
                try:
                    cur = anchors.read_head(self._head_of)
                except ValueError:
                    return  # unreadable: left for verify to report
                if cur is not None and (cur.seq >= row[0] or
                                        not self._has_entry(cur.seq, cur.hash)):
                    return
                anchors.write_head(self._head_of, anchors.Head(row[0], row[1], row[2]))
        except (OSError, sqlite3.Error) as exc:

            sys.stderr.write(f"warning: {self._head_of}: cannot update the head file ({exc}); "
                             "the records are committed\n")

    def _has_entry(self, seq: int, h: str) -> bool:
        return self._c().execute("SELECT 1 FROM audit WHERE seq = ? AND hash = ?",
                                 (seq, h)).fetchone() is not None

    @contextmanager
    def _read(self) -> Iterator[sqlite3.Connection]:
        """A read snapshot (deferred transaction) so several queries agree; inside an open
        snapshot (``snapshot()``) it reads in that one."""
        c = self._c()
        if c.in_transaction:
            try:
                yield c
            except _DB_ERRORS as exc:
                raise self._err(exc) from exc
            return
        try:
            c.execute("BEGIN")
            try:
                yield c
            finally:
                c.execute("COMMIT")
        except _DB_ERRORS as exc:
            raise self._err(exc) from exc

    def snapshot(self):
        """One read transaction for several calls: ``with st.snapshot(): ...`` (a report
        reads the whole store as of one moment, whatever a concurrent run commits)."""
        return self._read()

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
        self._new_head = (seq, h)
        return h

    def audit(self, actor: str, action: str, detail: dict) -> str:
        """Append an audit entry (who, what, details); return its hash."""
        if action in STORE_ACTIONS:
            raise StoreError(f"audit action '{action}' is reserved for the store itself")
        with self._write() as c:
            return self._audit_tx(c, actor, action, detail)

    def _audit_entries(self, c: sqlite3.Connection) -> list[AuditEntry]:
        return [AuditEntry(r[0], r[1], r[2], r[3], r[4],
                           rec.json_value(r[5], f"audit entry {r[0]}", "detail"), r[6])
                for r in c.execute("SELECT seq, prev_hash, created_at, actor, action, detail, "
                                   "hash FROM audit ORDER BY seq")]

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
        version = migrations.current_version(c)
        out += migrations.schema_problems(c, version)
        if version != migrations.LATEST and not self.readonly:
            out.append(f"schema version {version}, expected {migrations.LATEST}")
        for sha, size, data in c.execute("SELECT sha256, size, data FROM raw_files"):
            if hashlib.sha256(data).hexdigest() != sha or len(data) != size:
                out.append(f"raw file {sha}: its bytes do not match their SHA-256 (altered)")
        out += au.check_chain(entries)
        if self._head_of is not None:
            by_seq = {e.seq: e.hash for e in entries}
            top = max(by_seq, default=0)

            def held(seq: int, h: str) -> bool:
                if seq in by_seq:
                    return by_seq[seq] == h
                # newer than this read snapshot: a writer may have committed it (and moved
                # the head file) since the snapshot began; ask the database as it is now
                return seq > top and self._live_has(seq, h)

            out += anchors.problems(self._head_of, held)
        return out

    def _live_has(self, seq: int, h: str) -> bool:
        """Whether the store holds audit entry ``seq`` with hash ``h``, outside any snapshot."""
        try:
            conn = self._connect(self.path, self.readonly)
        except (sqlite3.Error, UnicodeDecodeError):
            return False
        try:
            return conn.execute("SELECT 1 FROM audit WHERE seq = ? AND hash = ?",
                                (seq, h)).fetchone() is not None
        except (sqlite3.Error, UnicodeDecodeError):
            return False
        finally:
            conn.close()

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
            _fsync(tmp)
            os.replace(tmp, dest)
            _fsync(dest.parent)
        except sqlite3.Error as exc:
            raise self._err(exc) from exc
        except OSError as exc:
            raise StoreError(f"cannot write the backup: {exc}", context=str(dest)) from exc
        finally:
            _remove_with_sidecars(tmp)
