"""The store's bulk paths agree with its row-by-row ones (fieldcal/store, docs/performance.md):
an import given as columns stores and digests exactly what the same rows as dicts do, and a
step result's digest taken from its stored text is the digest verify() recomputes."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st_

from fieldcal.errors import StoreError
from fieldcal.procedure.outcome import step_digest
from fieldcal.store import Store, canonical_json
from fieldcal.store.audit import digest, round_trips
from fieldcal.store.rows import COLUMNS


def rows():
    return [{"point": "P1", "round": 1, "x": 1.0, "y": -0.0, "z": 5e-324, "sigma": None, "line": 3,
             "column": 2, "text": "x=1 | y=-0 | z=5e-324", "time": None, "comment": None},
            {"point": "Pé", "round": 2, "x": 1e308, "y": 2.5, "z": -3.25, "sigma": [0.01, 0.02, 0.03],
             "line": 4, "column": None, "text": "sheet S: x=1e308", "time": "12:00", "comment": "ok"}]


def as_columns(obs):
    cols = {k: [] for k in COLUMNS}
    for o in obs:
        for k in COLUMNS:
            if k in ("sx", "sy", "sz"):
                cols[k].append(None if o["sigma"] is None else o["sigma"]["xyz".index(k[1])])
            else:
                cols[k].append(o[k])
    return cols


def import_entry(st, iid):
    with st._read() as c:
        return next(e.detail for e in st._audit_entries(c) if e.action == "import" and e.detail["import_id"] == iid)


def test_columns_and_dicts_store_and_digest_the_same(tmp_path):
    with Store.open(tmp_path / "a.db", create=True) as st:
        sha = st.add_raw_file("f.csv", b"raw")
        a = st.add_import("p", "S", None, sha, "csv", "mm", rows())
        b = st.add_import("p", "S", None, sha, "csv", "mm", as_columns(rows()))
        da, db_ = import_entry(st, a), import_entry(st, b)
        strip = [(o.point, o.round, o.x, o.y, o.z, o.sigma, o.line, o.column, o.text, o.time, o.comment)
                 for o in st.observations()]
        assert strip[:2] == strip[2:]
        assert math.copysign(1, strip[2][3]) == -1  # -0.0 kept
        # the rows differ only by their ids, so the digests differ; recomputed, each matches
        assert da["n_observations"] == db_["n_observations"] == 2
        assert st.verify() == []


def test_columns_are_checked_like_rows(tmp_path):
    with Store.open(tmp_path / "a.db", create=True) as st:
        sha = st.add_raw_file("f.csv", b"raw")
        bad = as_columns(rows())
        bad["x"][1] = float("nan")
        with pytest.raises(StoreError, match="observation 1"):
            st.add_import("p", "S", None, sha, "csv", "mm", bad)
        bad = as_columns(rows())
        bad["point"][0] = ""
        with pytest.raises(StoreError, match="observation 0"):
            st.add_import("p", "S", None, sha, "csv", "mm", bad)
        bad = as_columns(rows())
        bad["sy"][1] = None
        with pytest.raises(StoreError, match="sigma"):
            st.add_import("p", "S", None, sha, "csv", "mm", bad)
        ok = as_columns(rows())
        ok["x"][0] = 1  # an int is a number: stored as 1.0, as a dict row would be
        iid = st.add_import("p", "S", None, sha, "csv", "mm", ok)
        assert st.observations(import_id=iid)[0].x == 1.0 and st.imports() and st.verify() == []


@pytest.mark.parametrize("result", [{"a": [1.0, -0.0, float("nan")], "é": {"b": (1, None, True)}},
                                    {"k": {2: "two", 10: "ten"}}, {"t": [{"x": 1}, {5: 2.0, 40: 3.0}]}])
def test_step_result_digest_is_the_decoded_ones(tmp_path, result):
    with Store.open(tmp_path / "a.db", create=True) as st:
        rid = st.record_step("p", "s", "pass", "m", "d", result)
        with st._read() as c:
            entry = next(e.detail for e in st._audit_entries(c) if e.action == "step_run")
        stored = st.step_runs()[0].result
        assert entry["step_run_id"] == rid and entry["result_sha256"] == digest(stored)
        assert st.verify() == []


json_values = st_.recursive(
    st_.one_of(st_.none(), st_.booleans(), st_.integers(), st_.floats(), st_.text()),
    lambda kids: st_.one_of(st_.lists(kids, max_size=4), st_.lists(kids, max_size=3).map(tuple),
                            st_.dictionaries(st_.one_of(st_.text(max_size=3), st_.integers(-20, 20)), kids,
                                             max_size=4)),
    max_leaves=25)


@settings(max_examples=300, deadline=None)
@given(json_values)
def test_round_trips_means_the_canonical_text_is_stable(obj):
    try:
        text = canonical_json(obj)
    except StoreError:  # mixed key types cannot be sorted: not a result the store accepts
        return
    if round_trips(obj):
        assert canonical_json(json.loads(text)) == text


@pytest.mark.parametrize("provenance", [{"source": "s", "uncertainty": {"sens": {"P1": [[0.1, -0.0]]}}},
                                        {"by_round": {3: "a", 20: "b"}}])
def test_field_provenance_digest_is_the_decoded_ones(tmp_path, provenance):
    with Store.open(tmp_path / "a.db", create=True) as st:
        rid = st.record_step("p", "s", "pass", "m", "d", {"v": 1})
        fid = st.publish_field("F", {"P1": [1.0, 2.0, 3.0], "P2": [-0.0, 5e-324, 1e308]}, provenance, rid)
        with st._read() as c:
            entry = next(e.detail for e in st._audit_entries(c) if e.action == "publish_field")
        assert entry["field_id"] == fid and entry["provenance_sha256"] == digest(st.field_provenance("F"))
        assert st.field("F")["P2"] == [-0.0, 5e-324, 1e308] and st.verify() == []


@pytest.mark.parametrize("text", ["plain", "caf\u00e9", "del\x7f", "tab\t\"quote\"\\", "\u2028"])
def test_the_stored_texts_digest_is_the_step_digest_when_it_says_so(tmp_path, text):
    result = {"t": text, "v": [1.0, -0.0, float("nan"), 10**30], "n": {"k": None}}
    with Store.open(tmp_path / "a.db", create=True) as st:
        _, sha, same = st.record_step_text("p", "s", "pass", "m", "d", result)
    assert same == (text.isascii() and "\x7f" not in text)
    assert (sha == step_digest(result)) == same
