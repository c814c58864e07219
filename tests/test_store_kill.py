"""Kill safety of the campaign store (docs/records.md: the proof is a kill loop).

A real subprocess adds imports (and now and then a step run with a published field, or a
supersession) in a loop, printing each acknowledged id after its call returned. We SIGKILL it
at random moments, reopen the store, and check that verify() finds nothing wrong and that
every acknowledged import is there with exactly its observations, bit for bit.
"""

from __future__ import annotations

import functools
import os
import random
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from fieldcal.store import Store

KILLS = 20

CHILD = r'''
import random, sys

def make(seed):
    """The raw file and observations of import number ``seed`` (same in both processes)."""
    rng = random.Random(seed)
    special = [-0.0, 5e-324, 1e-300, 2.0 ** 60, 0.1 + 0.2]
    obs, lines = [], []
    for i in range(rng.randint(1, 12)):
        xyz = [rng.choice(special) if rng.random() < 0.1 else rng.uniform(-5e4, 5e4)
               for _ in range(3)]
        text = f"P{i},{xyz[0]!r},{xyz[1]!r},{xyz[2]!r}"
        sigma = None if rng.random() < 0.5 else [rng.uniform(0, 0.1) for _ in range(3)]
        obs.append({"point": f"P{i}", "round": 1 + seed % 3, "x": xyz[0], "y": xyz[1],
                    "z": xyz[2], "sigma": sigma, "line": i + 1, "column": None, "text": text,
                    "time": None, "comment": "ü" if i % 4 == 0 else None})
        lines.append(text)
    return ("\r\n".join(lines) + f"\r\n#{seed}\n").encode(), obs

if __name__ == "__main__":
    from fieldcal.store import Store
    db, seed0 = sys.argv[1], int(sys.argv[2])
    rng = random.Random(seed0)
    st = Store.open(db, create=True)
    while True:
        seed = rng.getrandbits(48)
        data, obs = make(seed)
        sha = st.add_raw_file(f"st{seed}.txt", data)
        iid = st.add_import("kill", f"ST{seed % 4}", None, sha, "csv", "mm", obs)
        print(f"I {iid} {seed}", flush=True)
        if seed % 5 == 0:
            run = st.record_step("kill", "fit", "pass", "ok", sha, {"seed": seed})
            fid = st.publish_field("external", {o["point"]: [o["x"], o["y"], o["z"]]
                                                for o in obs}, {"import": iid}, run)
            print(f"F {fid} {seed}", flush=True)
        if seed % 7 == 0:
            st.supersede_import(iid, "operator undo", "kill-test")
            print(f"S {iid}", flush=True)
'''

_ns: dict = {}
exec(compile(CHILD, "<kill-child>", "exec"), _ns)
make = _ns["make"]


@functools.cache
def _made(seed: int) -> tuple:
    return make(seed)


def bits(v):
    return None if v is None else struct.pack("<d", v)


def expected(o: dict) -> tuple:
    return (o["point"], o["round"], bits(o["x"]), bits(o["y"]), bits(o["z"]),
            None if o["sigma"] is None else tuple(bits(s) for s in o["sigma"]),
            o["line"], o["column"], o["text"], o["time"], o["comment"])


def stored(r) -> tuple:
    return (r.point, r.round, bits(r.x), bits(r.y), bits(r.z),
            None if r.sigma is None else tuple(bits(s) for s in r.sigma),
            r.line, r.column, r.text, r.time, r.comment)


@pytest.mark.skipif(sys.platform == "win32", reason="needs SIGKILL")
def test_sigkill_loses_no_acknowledged_import(tmp_path: Path) -> None:
    child = tmp_path / "child.py"
    child.write_text(CHILD, encoding="utf-8")
    db = tmp_path / "fieldcal.db"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    rng = random.Random(20240501)
    acked: dict[int, int] = {}          # import id -> seed
    fields: dict[int, int] = {}         # field id -> seed
    superseded: set[int] = set()
    killed_mid_run = 0
    for k in range(KILLS):
        proc = subprocess.Popen([sys.executable, str(child), str(db), str(k)], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        if k == 0:      # kill while the store is being created (a temp file, then renamed in)
            deadline = time.monotonic() + 10
            while not (db.exists() or any(tmp_path.glob(".fieldcal.db.*.new"))) and \
                    time.monotonic() < deadline:
                time.sleep(0.0005)
            time.sleep(rng.uniform(0.0, 0.005))
            first = b""
        else:
            # a loaded machine may take seconds to start the child: wait for its first
            # acknowledgement (the event), then kill at a random moment after it; a watchdog
            # ends a child that never answers, so the test cannot hang
            watchdog = threading.Timer(600, proc.kill)
            watchdog.start()
            try:
                first = proc.stdout.readline()
            finally:
                watchdog.cancel()
            assert first, "the child ended before its first acknowledgement: " + proc.stderr.read().decode()
            time.sleep(rng.uniform(0.0, 0.2))
        proc.send_signal(signal.SIGKILL)
        out, err = proc.communicate()
        out = first + out
        assert proc.returncode == -signal.SIGKILL, err.decode()
        lines = out.decode().split("\n")[:-1]          # complete lines only
        killed_mid_run += bool(lines)
        for line in lines:
            kind, *rest = line.split()
            if kind == "I":
                assert int(rest[0]) not in acked, "an import id was reused"
                acked[int(rest[0])] = int(rest[1])
            elif kind == "F":
                fields[int(rest[0])] = int(rest[1])
            else:
                superseded.add(int(rest[0]))
        if not db.exists():
            continue
        with Store.open(db, create=True) as st:
            assert st.verify() == []
            imports = {i.id: i for i in st.imports(include_superseded=True)}
            got: dict[int, list] = {}
            for r in st.observations(include_superseded=True):
                got.setdefault(r.import_id, []).append(stored(r))
            for iid, seed in acked.items():
                data, obs = _made(seed)
                imp = imports[iid]
                assert st.get_raw_file(imp.raw_sha256) == data
                assert got[iid] == [expected(o) for o in obs], f"import {iid} differs"
                if iid in superseded:
                    assert imp.superseded_by is not None
            history = {f.id: f.points for f in st.field_history("external")}
            for fid, seed in fields.items():
                assert history[fid] == {o["point"]: [o["x"], o["y"], o["z"]]
                                        for o in _made(seed)[1]}
    assert len(acked) > 20 and killed_mid_run >= KILLS - 5
