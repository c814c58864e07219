"""Tests of the campaign store (fieldcal/store): durability settings, round trips,
append-only, supersession, audit chain and verify()."""

from __future__ import annotations

import hashlib
import math
import os
import sqlite3
import struct
import threading
import time

import pytest

from fieldcal.errors import IntegrityError, StoreError
from fieldcal.store import GENESIS, Store, canonical_json
from fieldcal.store.audit import entry_hash
from fieldcal.store.migrations import APPEND_ONLY

RAW = b"P1,1.0,2.0,3.0\r\nP2,-0.0,5e-324,1e308\n\x00\xff trailing bytes"


def obs(point="P1", x=1.0, y=2.0, z=3.0, sigma=None, line=1, **kw):
    d = {"point": point, "round": 1, "x": x, "y": y, "z": z, "sigma": sigma, "line": line,
         "column": None, "text": f"{point} {x} {y} {z}", "time": None, "comment": None}
    d.update(kw)
    return d


def bits(v: float) -> bytes:
    return struct.pack("<d", v)


@pytest.fixture
def db(tmp_path):
    return tmp_path / "fieldcal.db"


@pytest.fixture
def st(db):
    with Store.open(db, create=True) as s:
        yield s


def raw_sql(db, *stmts, fk=True):
    c = sqlite3.connect(db, isolation_level=None)
    c.execute(f"PRAGMA foreign_keys = {'ON' if fk else 'OFF'}")
    for s in stmts:
        c.execute(s)
    c.close()


def test_open_missing_without_create_raises(db, tmp_path):
    with pytest.raises(StoreError, match="no campaign store"):
        Store.open(db)
    assert not db.exists()
    with pytest.raises(StoreError, match="folder"):
        Store.open(tmp_path)


def test_pragmas_and_strict_tables(st):
    c = st._c()
    assert c.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert c.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    assert c.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    assert c.execute("PRAGMA busy_timeout").fetchone()[0] >= 10000
    tables = c.execute("SELECT name, sql FROM sqlite_master WHERE type = 'table'").fetchall()
    assert {n for n, _ in tables} == set(APPEND_ONLY)
    assert all(sql.rstrip().endswith("STRICT") for _, sql in tables)


def test_raw_file_bit_exact_and_idempotent(st):
    sha = st.add_raw_file("a.txt", RAW)
    assert sha == hashlib.sha256(RAW).hexdigest()
    assert st.add_raw_file("copy.txt", RAW) == sha
    assert st.get_raw_file(sha) == RAW
    assert [e.action for e in st.audit_entries()].count("raw_file") == 1
    with pytest.raises(StoreError, match="no raw file"):
        st.get_raw_file("0" * 64)


def test_import_round_trip_bit_exact(st, db):
    sha = st.add_raw_file("a.txt", RAW)
    values = [obs("P1", -0.0, 5e-324, 1e308, sigma=[0.01, 1e-300, -0.0], line=1, column=4,
                  time="2024-05-01T10:00:00Z", comment="ünï"),
              obs("P2", 0.1 + 0.2, -123456.789012345678, 2.0**60, line=2)]
    iid = st.add_import("proc", "ST1", None, sha, "csv", "mm", values, actor="anna")
    st.close()
    with Store.open(db) as st2:
        (imp,) = st2.imports()
        assert (imp.id, imp.station, imp.round, imp.raw_sha256, imp.actor) == (
            iid, "ST1", None, sha, "anna")
        assert imp.created_at.endswith("Z") and imp.superseded_by is None
        rows = st2.observations(import_id=iid)
        assert [r.point for r in rows] == ["P1", "P2"]
        for r, v in zip(rows, values):
            assert [bits(a) for a in (r.x, r.y, r.z)] == [bits(v[k]) for k in "xyz"]
            assert (r.line, r.column, r.text, r.time, r.comment, r.round) == (
                v["line"], v["column"], v["text"], v["time"], v["comment"], v["round"])
            assert (r.procedure, r.station, r.import_id) == ("proc", "ST1", iid)
        assert [bits(s) for s in rows[0].sigma] == [bits(s) for s in values[0]["sigma"]]
        assert rows[1].sigma is None
        assert st2.verify() == []


def test_filters(st):
    sha = st.add_raw_file("a.txt", RAW)
    a = st.add_import("p1", "ST1", 1, sha, "csv", "mm", [obs("A")])
    b = st.add_import("p1", "ST2", 1, sha, "csv", "mm", [obs("B")])
    c = st.add_import("p2", "ST1", 1, sha, "csv", "mm", [obs("C")])
    assert [i.id for i in st.imports(procedure="p1")] == [a, b]
    assert [i.id for i in st.imports(station="ST1")] == [a, c]
    assert [o.point for o in st.observations(procedure="p1", station="ST2")] == ["B"]


@pytest.mark.parametrize("bad, match", [
    ({"x": math.nan}, "finite"), ({"y": math.inf}, "finite"), ({"z": "1.0"}, "number"),
    ({"sigma": [1.0, 2.0]}, "3 numbers"), ({"point": ""}, "point"), ({"line": 1.5}, "line"),
    ({"round": None}, "round"), ({"column": "A"}, "column"), ({"text": None}, "text"),
])
def test_bad_observation_leaves_nothing(st, bad, match):
    sha = st.add_raw_file("a.txt", RAW)
    head = st.audit_head()
    with pytest.raises(StoreError, match=match):
        st.add_import("p", "ST1", 1, sha, "csv", "mm", [obs("A"), {**obs("B"), **bad}])
    assert st.imports(include_superseded=True) == [] and st.audit_head() == head


def test_import_needs_its_raw_file(st):
    with pytest.raises(StoreError, match="no raw file") as err:
        st.add_import("p", "ST1", 1, "ab" * 32, "csv", "mm", [obs()])
    assert "add_raw_file" in err.value.hint
    assert st.observations(include_superseded=True) == []


def test_every_table_is_append_only(st):
    sha = st.add_raw_file("a.txt", RAW)
    iid = st.add_import("p", "ST1", 1, sha, "csv", "mm", [obs()])
    run = st.record_step("p", "fit", "pass", "ok", "d", {})
    st.publish_field("external", {"P1": [1.0, 2.0, 3.0]}, {}, run)
    st.add_level("p", "ST1", [0, 0, 1], "manual")
    st.supersede_import(iid, "wrong file", "anna")
    st.meta_set("campaign_id", "C1")
    c = st._c()
    for table in APPEND_ONLY:
        assert c.execute(f"SELECT count(*) FROM {table}").fetchone()[0] > 0, table
        for stmt in (f"UPDATE {table} SET rowid = rowid", f"DELETE FROM {table}"):
            with pytest.raises(sqlite3.IntegrityError, match="append-only"):
                c.execute(stmt)
    assert st.verify() == []


def test_supersede_import(st):
    sha = st.add_raw_file("a.txt", RAW)
    a = st.add_import("p", "ST1", 1, sha, "csv", "mm", [obs("A")])
    b = st.add_import("p", "ST1", 2, sha, "csv", "mm", [obs("B")])
    st.supersede_import(a, "operator undo", "anna")
    assert [i.id for i in st.imports()] == [b]
    assert [o.point for o in st.observations()] == ["B"]
    old = st.imports(include_superseded=True)[0]
    assert old.superseded_by is not None and old.supersede_reason == "operator undo"
    assert len(st.observations(include_superseded=True)) == 2
    with pytest.raises(StoreError, match="already superseded"):
        st.supersede_import(a, "again", "anna")
    with pytest.raises(StoreError, match="reason"):
        st.supersede_import(b, "  ", "anna")
    with pytest.raises(StoreError, match="no import"):
        st.supersede_import(999, "x", "anna")


def test_levels_latest(st):
    assert st.levels("p", "ST1") is None
    st.add_level("p", "ST1", [0.0, 0.0, 1.0], "manual")
    st.add_level("p", "ST1", [1e-6, -0.0, 1.0], "inclinometer", actor="anna")
    lv = st.levels("p", "ST1")
    assert [bits(u) for u in lv.up] == [bits(1e-6), bits(-0.0), bits(1.0)]
    assert lv.source == "inclinometer"
    with pytest.raises(StoreError):
        st.add_level("p", "ST1", [0, 1], "manual")


def test_steps_and_fields(st):
    result = {"rms_mm": 0.1 + 0.2, "n": 3, "nested": {"a": [1.5, None, "ü"]}, "nan": math.nan}
    r1 = st.record_step("p", "fit", "pass", "ok", "dig1", result)
    got = st.latest_step("p", "fit")
    assert got.id == r1 and got.result["rms_mm"] == 0.1 + 0.2 and math.isnan(got.result["nan"])
    assert got.result["nested"] == result["nested"]
    f1 = st.publish_field("external", {"A": [1.0, 2.0, 3.0], "B": [4.0, 5.0, 6.0]},
                          {"method": "bestfit", "rounds": [1, 2]}, r1)
    r2 = st.record_step("p", "fit", "warn", "ill-conditioned", "dig2", {})
    f2 = st.publish_field("external", {"B": [-0.0, 1.0, 2.0]}, {"method": "helmert"}, r2)
    assert f2 > f1
    assert st.field("external") == {"B": [0.0, 1.0, 2.0]}
    assert bits(st.field("external")["B"][0]) == bits(-0.0)
    assert st.field_provenance("external") == {"method": "helmert"}
    assert [f.id for f in st.field_history("external")] == [f1, f2]
    st.supersede_step(r2, "--redo", "anna")
    assert st.latest_step("p", "fit").id == r1
    assert list(st.field("external")) == ["A", "B"]          # order kept
    assert st.fields() == {"external": {"A": [1.0, 2.0, 3.0], "B": [4.0, 5.0, 6.0]}}
    assert [r.id for r in st.step_runs("p")] == [r1]
    assert [r.id for r in st.step_runs("p", include_superseded=True)] == [r1, r2]
    with pytest.raises(StoreError, match="superseded"):
        st.publish_field("x", {"A": [1.0]}, {}, r2)
    with pytest.raises(StoreError, match="outcome"):
        st.record_step("p", "fit", "ok", "", "", {})
    with pytest.raises(StoreError, match="finite"):
        st.publish_field("x", {"A": [math.nan]}, {}, r1)
    assert st.field("nope") is None and st.field_provenance("nope") is None
    assert st.verify() == []


def test_meta_latest_wins(st):
    assert st.meta_get("campaign_id") is None
    st.meta_set("campaign_id", "C-1")
    st.meta_set("campaign_id", "C-2")
    st.meta_set("site", {"name": "dock 3", "temp_C": 20.5})
    assert st.meta_get("campaign_id") == "C-2"
    assert st.meta_get("site") == {"name": "dock 3", "temp_C": 20.5}


def test_audit_chain(st):
    h1 = st.audit("anna", "note", {"why": "ü", "n": 1.5})
    h2 = st.audit("bob", "sign", {"report": "R1"})
    assert st.audit_head() == h2 and st.has_audit_hash(h1) and not st.has_audit_hash("x")
    entries = st.audit_entries()
    assert entries[0].prev_hash == GENESIS and [e.seq for e in entries] == list(
        range(1, len(entries) + 1))
    for prev, e in zip([GENESIS] + [e.hash for e in entries], entries):
        assert e.prev_hash == prev and e.created_at.endswith("Z")
        assert e.hash == entry_hash(prev, e.seq, e.created_at, e.actor, e.action, e.detail)
    assert entries[-2].detail == {"why": "ü", "n": 1.5}
    with pytest.raises(StoreError, match="reserved"):
        st.audit("anna", "import", {"import_id": 1})
    with pytest.raises(StoreError, match="JSON"):
        st.audit("anna", "note", {"x": object()})
    assert canonical_json({"b": 1, "a": "ü"}) == '{"a":"ü","b":1}'


def _tampered(db, *stmts, fk=True):
    triggers = [f"DROP TRIGGER IF EXISTS {t}_no_{v}" for t in APPEND_ONLY
                for v in ("update", "delete")]
    raw_sql(db, *triggers, *stmts, fk=fk)
    with Store.open(db) as s:
        return s.verify()


@pytest.fixture
def filled(db):
    with Store.open(db, create=True) as s:
        sha = s.add_raw_file("a.txt", RAW)
        s.add_import("p", "ST1", 1, sha, "csv", "mm", [obs("A"), obs("B")])
        run = s.record_step("p", "fit", "pass", "ok", "d", {"rms": 0.1})
        s.publish_field("external", {"A": [1.0, 2.0, 3.0]}, {"m": 1}, run)
        s.audit("anna", "note", {"x": 1})
        assert s.verify() == []
    return db


@pytest.mark.parametrize("stmt, expect", [
    ("UPDATE observations SET x = 1.0000000000000002 WHERE point = 'A'", "import 1"),
    ("DELETE FROM observations WHERE point = 'B'", "import 1"),
    ("UPDATE raw_files SET data = CAST('x' AS BLOB), size = 1", "raw file"),
    ("UPDATE audit SET detail = '{\"x\":2}' WHERE action = 'note'", "altered"),
    ("DELETE FROM audit WHERE action = 'note'", "audit"),
    ("UPDATE step_runs SET outcome = 'fail'", "step run 1"),
    ("UPDATE field_points SET value = 9.0 WHERE k = 0", "field 1"),
    ("INSERT INTO supersessions (import_id, reason, actor, created_at) "
     "VALUES (1, 'sneaky', 'eve', '2024-01-01T00:00:00Z')", "supersession"),
])
def test_verify_detects_tampering(filled, stmt, expect):
    problems = _tampered(filled, stmt)
    assert any(expect in p for p in problems), problems
    assert any("trigger" in p for p in problems)


def test_verify_detects_foreign_key_violation(filled):
    problems = _tampered(filled, "INSERT INTO observations (import_id, point, round, x, y, "
                         "z, line, text) VALUES (42, 'Z', 1, 1.0, 2.0, 3.0, 1, 'Z')", fk=False)
    assert any(p.startswith("foreign key: observations") for p in problems), problems


def test_corrupt_file_refused(filled):
    data = bytearray(filled.read_bytes())
    for i in range(4096, len(data) - 100, 4096):    # smash the start of every page but 1
        data[i:i + 64] = b"\xa5" * 64
    filled.write_bytes(bytes(data))
    with pytest.raises(IntegrityError):
        Store.open(filled)


def test_not_a_store(tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(IntegrityError):
        Store.open(junk)
    other = tmp_path / "other.db"
    raw_sql(other, "CREATE TABLE t (x)")
    with pytest.raises(StoreError, match="not a fieldcal"):
        Store.open(other)


def test_newer_schema_refused(db):
    Store.open(db, create=True).close()
    raw_sql(db, "INSERT INTO schema_version VALUES (99, '2030-01-01T00:00:00Z', '9.0')")
    with pytest.raises(StoreError, match="schema version 99") as err:
        Store.open(db)
    assert "upgrade" in err.value.hint


def test_backup(filled, tmp_path):
    dest = tmp_path / "bk" / "copy.db"
    dest.parent.mkdir()
    with Store.open(filled) as s:
        s.backup(dest)
        with pytest.raises(StoreError, match="itself"):
            s.backup(filled)
        want = (s.observations(), s.fields(), s.audit_head())
    assert sorted(p.name for p in dest.parent.iterdir()) == ["copy.db"]
    with Store.open(dest) as b:
        assert b.verify() == [] and (b.observations(), b.fields(), b.audit_head()) == want


def test_closed_store_raises(db):
    s = Store.open(db, create=True)
    s.close()
    s.close()
    with pytest.raises(StoreError, match="closed"):
        s.imports()


def test_two_writers_keep_one_chain(db):
    Store.open(db, create=True).close()
    errors = []

    def writer(name):
        try:
            with Store.open(db) as s:
                for i in range(15):
                    s.audit(name, "note", {"i": i})
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(n,)) for n in ("a", "b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    with Store.open(db) as s:
        assert s.verify() == [] and len(s.audit_entries()) == 32  # 2 schema versions + 30


def test_writer_waits_for_lock(db):
    Store.open(db, create=True).close()
    blocker = sqlite3.connect(db, isolation_level=None, check_same_thread=False)
    blocker.execute("BEGIN IMMEDIATE")
    threading.Timer(0.3, lambda: blocker.execute("COMMIT")).start()
    t0 = time.monotonic()
    with Store.open(db) as s:
        s.audit("a", "note", {})
    assert time.monotonic() - t0 >= 0.25
    blocker.close()


@pytest.mark.parametrize("bad", [{"text": "bad \udcff byte"}, {"line": 2**70}])
def test_unstorable_values_raise_store_error(st, bad):
    sha = st.add_raw_file("a.txt", RAW)
    with pytest.raises(StoreError, match="cannot be stored"):
        st.add_import("p", "ST1", 1, sha, "csv", "mm", [{**obs(), **bad}])
    assert st.imports() == [] and st.verify() == []


def test_text_with_nul_round_trips(st):
    sha = st.add_raw_file("a.txt", RAW)
    iid = st.add_import("p", "ST1", 1, sha, "csv", "mm", [obs(text="a\x00b")])
    assert st.observations(import_id=iid)[0].text == "a\x00b"


def test_meta_nan_does_not_fool_verify(st):
    st.meta_set("odd", {"v": math.nan})
    assert math.isnan(st.meta_get("odd")["v"]) and st.verify() == []


def test_new_store_schema_is_what_the_migrations_make(db, tmp_path):
    """A new store's schema is copied from a template built once per process: the same
    sqlite_master, application id and schema_version rows as migrating an empty file."""
    from fieldcal.store import migrations

    Store.open(db, create=True).close()
    plain = sqlite3.connect(tmp_path / "migrated.db", isolation_level=None)
    plain.execute("BEGIN IMMEDIATE")
    assert migrations.migrate(plain, "2026-01-01T00:00:00.000000Z", "x") == [1, 2]
    plain.execute("COMMIT")
    new = sqlite3.connect(db)
    assert migrations.schema_of(new) == migrations.schema_of(plain) == migrations.expected_schema(2)
    for pragma in ("application_id", "page_size", "user_version"):
        assert new.execute(f"PRAGMA {pragma}").fetchone() == plain.execute(f"PRAGMA {pragma}").fetchone()
    assert [r[0] for r in new.execute("SELECT version FROM schema_version ORDER BY version")] == [1, 2]
    with Store.open(db, readonly=True) as s:
        assert [(e.action, e.detail["version"]) for e in s.audit_entries()] == [
            ("schema_migrated", 1), ("schema_migrated", 2)]
        assert s.verify() == []
    new.close()
    plain.close()


def test_require_intact_returns_the_entries_it_checked(filled):
    with Store.open(filled, readonly=True) as s, s.snapshot():
        assert s.require_intact() == s.audit_entries()
        assert [e.action for e in s.require_intact()][-1] == "note"


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork only")
def test_a_forked_child_makes_a_store_while_the_parent_holds_the_schema_lock(tmp_path):
    # a batch worker is forked; had another thread of the parent held the template's lock at
    # the fork, a child inheriting that lock would wait for ever on its first new store
    from fieldcal.store import migrations

    migrations.copy_schema(sqlite3.connect(":memory:"))  # the parent's template exists
    with migrations._TEMPLATE_LOCK:
        pid = os.fork()
        if pid == 0:  # the child: a store of its own, then out without pytest's teardown
            code = 1
            try:
                Store.open(tmp_path / "child.db", create=True).close()
                code = 0
            finally:
                os._exit(code)
    deadline = time.monotonic() + 300  # a guard against a hang, not a timing: it ends at once
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() > deadline:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            pytest.fail("the forked child hung on the schema lock")
        time.sleep(0.01)
    assert os.waitstatus_to_exitcode(status) == 0
    with Store.open(tmp_path / "child.db") as st:
        assert st is not None
