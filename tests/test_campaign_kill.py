"""Kill safety (docs/records.md): SIGKILL a real `fieldcal run` at random
moments; after each kill the store passes verify, every acknowledged import is there, and
finishing the run gives the same results as an uninterrupted run."""

import json
import shutil
import signal
import subprocess
import sys
import time

import numpy as np

from fieldcal.store import Store
from tests.campaign_helpers import make_campaign, seed_site

KILLS = 16


def run_cli(folder, timeout=120):
    return subprocess.run([sys.executable, "-m", "fieldcal", "run", str(folder), "--json"],
                          capture_output=True, text=True, timeout=timeout)


def snapshot(db):
    with Store.open(db) as st:
        problems = st.verify()
        imports = {(i.procedure, i.station, i.raw_sha256, i.id) for i in st.imports()}
        obs = {(o.import_id, o.point, o.round, o.x, o.y, o.z) for o in st.observations()}
    return problems, imports, obs


def test_sigkill_loop_loses_nothing_and_finishes_identically(tmp_path):
    site = seed_site(seed=6)
    folder = make_campaign(tmp_path, site, "killed")
    reference = make_campaign(tmp_path, site, "reference")
    ref = run_cli(reference)
    assert ref.returncode == 0, ref.stderr
    ref_out = json.loads(ref.stdout)

    rng = np.random.default_rng(4)
    db = folder / "fieldcal.db"
    seen_imports, seen_obs = set(), set()
    kills = 0
    for _ in range(KILLS):
        proc = subprocess.Popen([sys.executable, "-m", "fieldcal", "run", str(folder), "--json"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(float(rng.uniform(0.05, 0.7)))  # start-up is ~0.3 s, the run ~0.3 s
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait()
        if not db.exists():
            continue
        problems, imports, obs = snapshot(db)
        assert problems == []
        assert seen_imports <= imports and seen_obs <= obs  # nothing acknowledged is lost
        seen_imports, seen_obs = imports, obs
    assert kills >= 3, "the kills should land while the run is working"
    final = run_cli(folder)
    assert final.returncode == 0, final.stderr
    out = json.loads(final.stdout)
    assert out["fields"] == ref_out["fields"]
    assert out["consistency"] == ref_out["consistency"]
    assert [(s["procedure"], s["id"], s["outcome"]) for s in out["steps"]] == \
        [(s["procedure"], s["id"], s["outcome"]) for s in ref_out["steps"]]
    problems, imports, _ = snapshot(db)
    assert problems == []
    # no export was imported twice, whatever the kills did
    assert len(imports) == len(snapshot(reference / "fieldcal.db")[1])
    shutil.rmtree(folder)
