"""Store.write_group(): several writes committed as one transaction, each still
all-or-nothing (docs/performance.md)."""

from __future__ import annotations

import sqlite3

import pytest

from fieldcal.store import Store, anchors

RAW = b"P1,1.0,2.0,3.0\n"


def obs(point):
    return {"point": point, "round": 1, "x": 1.0, "y": 2.0, "z": 3.0, "sigma": None, "line": 1,
            "column": None, "text": point, "time": None, "comment": None}


def committed_entries(db) -> int:
    c = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return c.execute("SELECT count(*) FROM audit").fetchone()[0]
    finally:
        c.close()


@pytest.fixture
def st(tmp_path):
    with Store.open(tmp_path / "fieldcal.db", create=True) as s:
        yield s


def test_group_commits_once_at_its_end(st):
    before = committed_entries(st.path)
    head = anchors.read_head(st.path)
    with st.write_group():
        sha = st.add_raw_file("a.txt", RAW)
        st.add_import("p", "ST1", None, sha, "csv", "mm", [obs("A"), obs("B")])
        with st.write_group():  # a nested group joins the outer one
            st.meta_set("k", 1)
        assert len(st.imports()) == 1 and st.meta_get("k") == 1  # the group sees its own writes
        assert committed_entries(st.path) == before  # others do not, yet
        assert anchors.read_head(st.path) == head
    assert committed_entries(st.path) == before + 3
    assert anchors.read_head(st.path).hash == st.audit_head()
    assert st.verify() == []


def test_failed_write_in_a_group_is_undone_alone(st):
    with st.write_group():
        st.meta_set("a", 1)
        with pytest.raises(RuntimeError):
            with st._write() as c:
                c.execute("INSERT INTO meta (key, value, actor, created_at) VALUES "
                          "('b', '2', 'x', '2026-01-01T00:00:00Z')")
                raise RuntimeError("fails after its insert")
        st.meta_set("c", 3)
    assert (st.meta_get("a"), st.meta_get("b"), st.meta_get("c")) == (1, None, 3)
    assert st.verify() == []


def test_group_left_by_an_exception_keeps_what_succeeded(st):
    before = committed_entries(st.path)
    with pytest.raises(KeyError):
        with st.write_group():
            st.meta_set("a", 1)
            raise KeyError("the step failed after a write")
    assert committed_entries(st.path) == before + 1 and st.meta_get("a") == 1
    assert anchors.read_head(st.path).hash == st.audit_head()
    assert st.verify() == []


def test_no_write_no_transaction(st):
    with st.write_group():
        assert st.meta_get("nothing") is None
    assert not st._c().in_transaction
