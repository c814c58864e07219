"""Stateful property test of the campaign store (docs/records.md): every import
comes back bit-exact after any sequence of operations and reopenings."""

from __future__ import annotations

import math
import shutil
import struct
import tempfile
from pathlib import Path

import hypothesis.strategies as st
import pytest
from hypothesis import HealthCheck, settings
from hypothesis.stateful import Bundle, RuleBasedStateMachine, consumes, invariant, precondition, rule

from fieldcal.errors import StoreError
from fieldcal.store import Store

finite = st.floats(allow_nan=False, allow_infinity=False)   # includes -0.0 and subnormals
names = st.text(min_size=1, max_size=8)                     # hypothesis: no lone surrogates
reasons = names.filter(str.strip)
opt_text = st.none() | st.text(max_size=12)
observation = st.fixed_dictionaries({
    "point": names, "round": st.integers(0, 9), "x": finite, "y": finite, "z": finite,
    "sigma": st.none() | st.lists(finite, min_size=3, max_size=3),
    "line": st.integers(1, 10**6), "column": st.none() | st.integers(1, 99),
    "text": st.text(max_size=20), "time": opt_text, "comment": opt_text,
})


def bits(v):
    return None if v is None else struct.pack("<d", v)


def sigma_bits(sigma):
    return None if sigma is None else tuple(bits(s) for s in sigma)


def obs_key(o: dict) -> tuple:
    """An observation dict with every float as its 8 bytes."""
    return (o["point"], o["round"], bits(o["x"]), bits(o["y"]), bits(o["z"]),
            sigma_bits(o["sigma"]), o["line"], o["column"], o["text"], o["time"], o["comment"])


def row_key(r) -> tuple:
    """The same for an ObservationRow read back from the store."""
    return (r.point, r.round, bits(r.x), bits(r.y), bits(r.z), sigma_bits(r.sigma), r.line,
            r.column, r.text, r.time, r.comment)


class StoreMachine(RuleBasedStateMachine):
    imports = Bundle("imports")
    steps = Bundle("steps")

    def __init__(self) -> None:
        super().__init__()
        self.dir = Path(tempfile.mkdtemp(prefix="fieldcal-store-"))
        self.db = self.dir / "fieldcal.db"
        self.st = Store.open(self.db, create=True)
        self.raw: dict[str, bytes] = {}
        self.model: dict[int, tuple] = {}          # import id -> (sha, station, obs keys)
        self.superseded: set[int] = set()
        self.runs: dict[int, bool] = {}            # step run id -> superseded
        self.published: list[tuple] = []           # (field id, name, run id, points)

    def teardown(self) -> None:
        try:
            assert self.st.verify() == []
        finally:
            self.st.close()
            shutil.rmtree(self.dir, ignore_errors=True)

    @rule(target=imports, data=st.binary(max_size=200), station=st.sampled_from("AB"),
          obs=st.lists(observation, max_size=6), rnd=st.none() | st.integers(0, 5))
    def add_import(self, data, station, obs, rnd):
        sha = self.st.add_raw_file("export.txt", data)
        self.raw[sha] = data
        iid = self.st.add_import("proc", station, rnd, sha, "csv", "mm", obs, actor="hyp")
        assert iid not in self.model
        self.model[iid] = (sha, station, [obs_key(o) for o in obs])
        return iid

    @precondition(lambda self: self.raw)
    @rule(data=st.data())
    def add_same_raw_again(self, data):
        sha = data.draw(st.sampled_from(sorted(self.raw)))
        assert self.st.add_raw_file("other-name.txt", self.raw[sha]) == sha

    @rule(obs=st.lists(observation, min_size=1, max_size=3),
          bad=st.sampled_from([math.nan, math.inf, "1.0", None]))
    def bad_import_leaves_nothing(self, obs, bad):
        sha = self.st.add_raw_file("bad.txt", b"bad")
        self.raw[sha] = b"bad"
        head = self.st.audit_head()
        obs[-1] = {**obs[-1], "x": bad}
        with pytest.raises(StoreError):
            self.st.add_import("proc", "A", 1, sha, "csv", "mm", obs)
        assert self.st.audit_head() == head

    @rule(iid=consumes(imports), reason=reasons)
    def supersede(self, iid, reason):
        self.st.supersede_import(iid, reason, "hyp")
        self.superseded.add(iid)

    @rule(target=steps, result=st.dictionaries(names, finite | st.integers() | names))
    def record_step(self, result):
        rid = self.st.record_step("proc", "fit", "pass", "ok", "d", result)
        assert self.st.step_runs(include_superseded=True)[-1].result == result
        self.runs[rid] = False
        return rid

    @rule(rid=steps, name=st.sampled_from(["external", "inner/multipoint"]),
          points=st.dictionaries(names, st.lists(finite, min_size=1, max_size=3), max_size=4))
    def publish(self, rid, name, points):
        if self.runs[rid]:
            with pytest.raises(StoreError):
                self.st.publish_field(name, points, {"run": rid}, rid)
            return
        fid = self.st.publish_field(name, points, {"run": rid}, rid)
        self.published.append((fid, name, rid, {p: [bits(v) for v in vs]
                                                for p, vs in points.items()}))

    @rule(rid=consumes(steps))
    def supersede_step(self, rid):
        self.st.supersede_step(rid, "--redo", "hyp")
        self.runs[rid] = True

    @rule()
    def reopen(self):
        self.st.close()
        self.st = Store.open(self.db)
        assert self.st.verify() == []

    @invariant()
    def imports_come_back_bit_exact(self):
        rows = {i.id: i for i in self.st.imports(include_superseded=True)}
        assert set(rows) == set(self.model)
        got: dict[int, list] = {iid: [] for iid in self.model}
        for r in self.st.observations(include_superseded=True):
            got[r.import_id].append(row_key(r))
        for iid, (sha, station, obs) in self.model.items():
            assert rows[iid].raw_sha256 == sha and rows[iid].station == station
            assert got[iid] == obs
            assert (rows[iid].superseded_by is not None) == (iid in self.superseded)
            assert self.st.get_raw_file(sha) == self.raw[sha]
        assert {i.id for i in self.st.imports()} == set(self.model) - self.superseded

    @invariant()
    def current_fields(self):
        want = {}
        for _fid, name, rid, pts in self.published:
            if not self.runs[rid]:
                want[name] = pts
        got = {n: {p: [bits(v) for v in vs] for p, vs in pts.items()}
               for n, pts in self.st.fields().items()}
        assert got == want


StoreMachine.TestCase.settings = settings(
    max_examples=40, stateful_step_count=20, deadline=None,
    suppress_health_check=[HealthCheck.too_slow])
test_store_state_machine = StoreMachine.TestCase
