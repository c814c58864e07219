"""The store's tamper-evidence: REPLACE refused by the schema, triggers checked by their SQL,
lost history (empty file, no schema, truncated chain) detected by the anchors, every column
covered, damage reported (never a crash), read-only opening, and stores of the previous
version still open (docs/records.md)."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.errors import IntegrityError, StoreError
from fieldcal.store import Store, anchors
from fieldcal.store.migrations import LATEST

LEGACY = Path(__file__).parent / "data" / "store" / "legacy-v1.db"  # written by fieldcal 1 (schema 1)
RAW = b"A 1 2 3\n"


def obs(point="A", **kw):
    return {"point": point, "round": 1, "x": 1.0, "y": 2.0, "z": 3.0, "line": 1,
            "text": f"{point} 1 2 3", **kw}


def raw_sql(db, *stmts):
    c = sqlite3.connect(db, isolation_level=None)
    try:
        for s in stmts:
            c.execute(s)
    finally:
        c.close()


@pytest.fixture
def filled(tmp_path):
    db = tmp_path / "fieldcal.db"
    with Store.open(db, create=True) as s:
        sha = s.add_raw_file("a.txt", RAW, actor="anna")
        iid = s.add_import("p", "ST1", 1, sha, "csv", "mm", [obs("A"), obs("B")], actor="anna")
        s.add_level("p", "ST1", [0.0, 0.0, 1.0], "levelled", actor="anna")
        run = s.record_step("p", "fit", "pass", "ok", "d", {"rms": 0.1}, actor="anna")
        s.publish_field("external", {"A": [1.0, 2.0, 3.0]}, {"m": 1}, run, actor="anna")
        s.meta_set("campaign", "C-1", actor="anna")
        s.supersede_import(iid, "wrong file", "anna")
        s.audit("anna", "note", {"x": 1})
        assert s.verify() == []
    return db


@pytest.mark.parametrize("stmt", [
    "INSERT OR REPLACE INTO observations (id, import_id, point, round, x, y, z, line, text) "
    "VALUES (1, 1, 'A', 1, 9.0, 9.0, 9.0, 1, 'A 9 9 9')",
    "REPLACE INTO raw_files VALUES ((SELECT sha256 FROM raw_files), 'b.txt', 1, x'41', 't')",
    "INSERT OR REPLACE INTO audit SELECT seq, prev_hash, created_at, actor, action, '{}', hash "
    "FROM audit WHERE seq = 1",
    "INSERT OR REPLACE INTO supersessions (import_id, reason, actor, created_at) "
    "VALUES (1, 'sneaky', 'eve', 't')",
    "INSERT INTO step_runs SELECT * FROM step_runs WHERE true ON CONFLICT DO NOTHING",
])
def test_replace_is_refused_by_the_schema(filled, stmt):
    with pytest.raises(sqlite3.IntegrityError, match="append-only"):
        raw_sql(filled, stmt)
    with Store.open(filled) as s:
        assert s.verify() == []


def test_trigger_replaced_by_a_no_op_is_found(filled):
    raw_sql(filled, "DROP TRIGGER observations_no_delete",
            "CREATE TRIGGER observations_no_delete BEFORE DELETE ON observations BEGIN "
            "SELECT 1; END", "DELETE FROM observations WHERE point = 'B'")
    with Store.open(filled) as s:
        problems = s.verify()
        assert any("trigger observations_no_delete differs" in p for p in problems), problems
        assert any("import 1: content differs" in p for p in problems), problems
        with pytest.raises(IntegrityError, match="observations_no_delete"):
            s.require_intact()


def test_added_trigger_and_table_are_found(filled):
    raw_sql(filled, "CREATE TABLE notes (x)",
            "CREATE TRIGGER sneak AFTER INSERT ON audit BEGIN SELECT 1; END")
    with Store.open(filled) as s:
        problems = s.verify()
    assert any("unexpected table notes" in p for p in problems)
    assert any("unexpected trigger sneak" in p for p in problems)


@pytest.mark.parametrize("stmt, expect", [
    ("UPDATE imports SET actor = 'eve'", "import 1: actor 'eve'"),
    ("UPDATE step_runs SET actor = 'eve'", "step run 1: actor 'eve'"),
    ("UPDATE levels SET actor = 'eve'", "level 1: actor 'eve'"),
    ("UPDATE meta SET actor = 'eve'", "meta 1: actor 'eve'"),
    ("UPDATE meta SET created_at = '2020-01-01T00:00:00.000000Z'", "meta 1: content"),
    ("UPDATE supersessions SET actor = 'eve'", "supersession 1: actor"),
    ("UPDATE supersessions SET created_at = '2020-01-01T00:00:00.000000Z'", "supersession 1"),
    ("UPDATE schema_version SET applied_at = '2020-01-01T00:00:00.000000Z' WHERE version = 2",
     "schema version 2"),
])
def test_every_column_is_covered(filled, stmt, expect):
    triggers = [r[0] for r in sqlite3.connect(filled).execute(
        "SELECT name FROM sqlite_master WHERE type = 'trigger' AND name LIKE '%_no_update'")]
    raw_sql(filled, *[f"DROP TRIGGER {t}" for t in triggers], stmt)
    with Store.open(filled, readonly=True) as s:
        problems = s.verify()
    assert any(expect in p for p in problems), problems


@pytest.mark.parametrize("table, col, where, expect", [
    ("step_runs", "result", "id = 1", "step run 1: its result is not valid JSON"),
    ("fields", "provenance", "id = 1", "field 1: its provenance is not valid JSON"),
    ("meta", "value", "id = 1", "meta 1 (campaign): its value is not valid JSON"),
    ("audit", "detail", "seq = 3", "audit entry 3: its detail is not valid JSON"),
])
def test_corrupt_json_is_damage_naming_the_entry(filled, table, col, where, expect):
    raw_sql(filled, f"DROP TRIGGER {table}_no_update",
            f"UPDATE {table} SET {col} = '{{not json' WHERE {where}")
    with Store.open(filled, readonly=True) as s:
        problems = s.verify()
        assert any(expect in p for p in problems), problems
        with pytest.raises(IntegrityError, match="not valid JSON"):
            s.require_intact()


def test_empty_store_file_is_lost_history(tmp_path):
    db = tmp_path / "fieldcal.db"
    db.write_bytes(b"")
    for kw in ({}, {"create": True}, {"readonly": True}):
        with pytest.raises(IntegrityError, match="empty"):
            Store.open(db, **kw)
    assert db.stat().st_size == 0  # nothing was created in its place


def test_store_without_schema_is_lost_history(tmp_path):
    db = tmp_path / "fieldcal.db"
    raw_sql(db, "PRAGMA journal_mode = WAL", "CREATE TABLE x (a)", "DROP TABLE x")
    with pytest.raises(IntegrityError, match="no fieldcal schema"):
        Store.open(db, create=True)


def test_wal_only_store_is_lost_history(filled):
    wal = Path(f"{filled}-wal")
    wal.write_bytes(b"\0" * 32)
    filled.unlink()
    with pytest.raises(IntegrityError, match="-wal file"):
        Store.open(filled, create=True)


def test_missing_store_with_anchors_is_lost_history(filled):
    filled.unlink()
    with pytest.raises(IntegrityError, match="head file"):
        Store.open(filled, create=True)
    assert not filled.exists()


def test_new_store_appears_complete(tmp_path):
    db = tmp_path / "fieldcal.db"
    with Store.open(db, create=True) as s:
        assert [e.action for e in s.audit_entries()] == ["schema_migrated"] * LATEST
        head = anchors.read_head(db)
        assert head.seq == LATEST and head.hash == s.audit_head()
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("fieldcal.db-")) \
        == ["fieldcal.db", "fieldcal.db.anchor.lock", "fieldcal.db.head"]


def test_truncated_history_is_found_by_the_head_file(filled, tmp_path):
    """Cut the newest records and their audit entries: the chain left is valid, the head
    file beside the store shows what is gone, and later writes never hide it."""
    copy = tmp_path / "before.db"
    with Store.open(filled) as s:
        n = len(s.audit_entries())
        s.backup(copy)
        s.audit("anna", "note", {"x": 2})
        s.record_step("p", "fit2", "pass", "ok", "d", {}, actor="anna")
    assert anchors.read_head(filled).seq == n + 2
    shutil.copyfile(copy, filled)  # the store replaced by its older copy
    with Store.open(filled) as s:
        problems = s.verify()
        assert any(f"head file: it records audit entry {n + 2}" in p for p in problems), problems
        s.audit("eve", "note", {"x": 3})
        s.audit("eve", "note", {"x": 4})
        s.audit("eve", "note", {"x": 5})
        assert any("head file" in p for p in s.verify())  # the head did not move
    assert anchors.read_head(filled).seq == n + 2


def test_read_only_open_writes_nothing(filled):
    """No migration, no WAL set-up, no head file: only SQLite's own -shm/-wal bookkeeping
    (and none of that when it cannot be made: the file is then read as immutable)."""
    folder = filled.parent
    anchors.head_path(filled).unlink()
    data = filled.read_bytes()
    with Store.open(filled, readonly=True) as s:
        assert s.verify() == [] and s.meta_get("campaign") == "C-1"
        with pytest.raises(StoreError, match="read-only"):
            s.audit("a", "note", {})
    assert filled.read_bytes() == data and not anchors.head_path(filled).exists()
    shutil.copyfile(LEGACY, filled)
    with Store.open(filled, readonly=True) as s:
        assert s.verify() == []
    assert filled.read_bytes() == LEGACY.read_bytes()
    assert sorted(p.name for p in folder.iterdir() if "-" not in p.name) == [
        "fieldcal.db", "fieldcal.db.anchor.lock"]


def test_legacy_store_opens_migrates_and_keeps_its_chain(tmp_path):
    db = tmp_path / "fieldcal.db"
    shutil.copyfile(LEGACY, db)
    with Store.open(db, readonly=True) as s:  # a read does not migrate
        assert s.verify() == []
        assert s.meta_get("campaign") == "LEGACY-1"
    with Store.open(db) as s:
        assert s.verify() == []
        acts = [e.action for e in s.audit_entries()]
        assert acts[0] == "schema_migrated" and acts[-1] == "schema_migrated"
        assert s.audit_entries()[-1].detail["version"] == LATEST
        with pytest.raises(sqlite3.IntegrityError, match="append-only"):
            s._c().execute("INSERT OR REPLACE INTO meta SELECT * FROM meta")
    raw_sql(db, "DROP TRIGGER imports_no_update", "UPDATE imports SET actor = 'eve'",
            "DROP TRIGGER meta_no_update",
            "UPDATE meta SET created_at = '2001-01-01T00:00:00.000000Z'")
    with Store.open(db, readonly=True) as s:
        problems = s.verify()
    assert any("import 1: actor 'eve'" in p for p in problems), problems
    assert any("meta 1: created_at 2001" in p for p in problems), problems


def test_report_events_between_commits_move_the_head(filled):
    with Store.open(filled) as s:
        h = s.audit("anna", "report_written", {"sha256": "x"})
    assert json.loads(anchors.head_path(filled).read_text())["hash"] == h


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flips=st.lists(st.tuples(st.integers(100, 106_000), st.integers(0, 7)), min_size=1, max_size=8))
def test_bit_flips_are_damage_never_a_crash(tmp_path, flips):
    """Random bit flips in a store: it reads clean (the flip hit unused space) or the open /
    verify reports damage, exit 1; never another exception (the fuzz family 'store')."""
    data = bytearray(LEGACY.read_bytes())
    for pos, bit in flips:
        data[pos % len(data)] ^= 1 << bit
    db = tmp_path / "flipped.db"
    for q in (db, Path(f"{db}-wal"), Path(f"{db}-shm")):
        if q.exists():
            q.unlink()
    db.write_bytes(bytes(data))
    try:
        with Store.open(db, readonly=True) as s:
            s.verify()
            s.meta_get("campaign")
    except StoreError as exc:
        assert exc.exit_code == 1, exc


def test_restore_accepted_on_purpose(filled, tmp_path):
    """An older copy restored on purpose: accept-history records it, retires the anchors that
    name the lost entries (kept beside the store) and the store verifies again."""
    copy = tmp_path / "before.db"
    with Store.open(filled) as s:
        s.backup(copy)
        s.audit("anna", "note", {"x": 2})
    shutil.copyfile(copy, filled)
    with Store.open(filled) as s:
        with pytest.raises(StoreError, match="reason"):
            s.accept_history("anna", " ")
        detail = s.accept_history("anna", "disk failed; Monday's backup")
        assert detail["problems"] and detail["retired"] == [
            n for n in detail["retired"] if n.startswith("fieldcal.db.head.retired-")]
        assert s.verify() == []
        e = s.audit_entries()[-1]
        assert e.action == "history_accepted" and e.detail["reason"] == "disk failed; Monday's backup"
        assert s.accept_history("anna", "again") == {}
    assert (filled.parent / detail["retired"][0]).exists()
    assert anchors.read_head(filled).hash == e.hash


def test_accept_history_refused_on_an_altered_store(filled, tmp_path):
    copy = tmp_path / "before.db"
    with Store.open(filled) as s:
        s.backup(copy)
        s.audit("anna", "note", {"x": 2})
    shutil.copyfile(copy, filled)
    raw_sql(filled, "DROP TRIGGER imports_no_update", "UPDATE imports SET actor = 'eve'")
    with Store.open(filled) as s:
        with pytest.raises(IntegrityError, match="besides its anchors"):
            s.accept_history("anna", "restore")


def test_temp_files_of_killed_creators_are_removed(tmp_path):
    import subprocess
    import sys

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f".fieldcal.db.{dead}.new"
    stale.write_bytes(b"half a store")
    Path(f"{stale}-journal").write_bytes(b"x")
    with Store.open(tmp_path / "fieldcal.db", create=True) as s:
        assert s.verify() == []
    assert not stale.exists() and not Path(f"{stale}-journal").exists()


def test_read_only_open_when_sqlite_cannot_make_its_shm(filled, monkeypatch):
    """On a full disk SQLite fails to set up the -shm file of a read-only WAL reader (checked
    by hand on a full tmpfs): fieldcal then reads the main file as immutable."""
    from fieldcal.store import connection

    real = sqlite3.connect

    def full_disk(target, *a, **k):
        if "mode=ro" in str(target) and "immutable" not in str(target):
            Path(f"{filled}-wal").write_bytes(b"")  # what the failed attempt leaves
            raise sqlite3.OperationalError("disk I/O error")
        return real(target, *a, **k)

    monkeypatch.setattr(connection.sqlite3, "connect", full_disk)
    with Store.open(filled, readonly=True) as s:
        assert s.verify() == [] and s.meta_get("campaign") == "C-1"


def test_head_moved_by_a_writer_after_the_snapshot_began(filled):
    """A check reading one snapshot while another process commits (and moves the head file)
    is not fooled into reporting lost history."""
    with Store.open(filled, readonly=True) as reader, reader.snapshot():
        n = len(reader.audit_entries())  # the snapshot begins here
        with Store.open(filled) as writer:
            writer.audit("anna", "note", {"x": 2})
        assert anchors.read_head(filled).seq == n + 1
        assert reader.verify() == []
        assert len(reader.audit_entries()) == n
