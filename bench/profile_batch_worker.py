"""Where a batch worker's CPU goes per campaign: `fieldcal batch --report --sign` work done
in one process (as a worker does it), timed by phase with the process CPU clock (no
profiler overhead). The propagation and risk of every step (procedure/uncertainty.py,
procedure/risk.py, core/chains.py) are timed apart from the rest of the run, so what the
rest costs can be told from what the uncertainty work costs.

    python bench/profile_batch_worker.py [--campaigns 6]

Prints one JSON object: ms of CPU per campaign by phase, median over the campaigns after
the first (the first pays for the process's imports and caches, reported apart).
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# as `fieldcal` itself does before numpy is imported (fieldcal/cli/__init__.py): without the
# cap, numpy's BLAS threads spin on the 3x3 algebra and the uncertainty phases cost 2-3x more
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

PASS = "bench-batch-passphrase"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--campaigns", type=int, default=6)
    args = ap.parse_args()
    from fieldcal.app import batch as B
    from fieldcal.procedure import risk
    from fieldcal.procedure import uncertainty as uq
    from fieldcal.procedure.kinds import publish
    from fieldcal.report import signing
    from fieldcal.report import writer as W
    from fieldcal.resources import shipped
    from fieldcal.sim.site import load_site, simulate

    acc: dict[str, float] = collections.defaultdict(float)

    def timed(mod, name, label):
        f = getattr(mod, name)

        @functools.wraps(f)
        def g(*a, **k):
            t = time.process_time()
            try:
                return f(*a, **k)
            finally:
                acc[label] += time.process_time() - t
        setattr(mod, name, g)

    # the uncertainty work, wherever a step kind calls it (none of these calls another)
    for mod, name in ((risk, "round_tolerance"), (risk, "fit_tolerance"), (risk, "consistency_en"),
                      (risk, "consistency_tolerance"),
                      (uq, "pose_covariances"), (uq, "level_check"), (uq, "method_agreement"),
                      (publish, "published_uncertainty")):
        timed(mod, name, f"run: uncertainty and risk: {name}")
    timed(B, "run", "run (all)")
    timed(W, "gather", "report: gather from the store")
    timed(W, "render", "report: render the sheets")
    timed(W, "save", "report: save (zip, fsync, rename)")
    timed(signing, "add_signature", "report: sign")
    timed(W, "write_checkpoint", "report: checkpoint")
    timed(B, "write_report", "report (all)")

    tmp = Path(tempfile.mkdtemp(prefix="fieldcal-profile-worker-"))
    try:
        site = load_site(shipped("templates", "site-seed-hall.yaml"))
        dirs = [str(simulate(site.model_copy(update={"seed": 1000 + k}), tmp / f"c{k:03d}"))
                for k in range(args.campaigns)]
        keys = tmp / "keys"
        subprocess.run([sys.executable, "-m", "fieldcal", "keys", "new", "--id", "bench", "--name", "Bench",
                        "--dir", str(keys)], env=dict(os.environ, FIELDCAL_PASSPHRASE=PASS), check=True,
                       capture_output=True)
        t0 = time.process_time()
        opts = B.BatchReport("bench", "prepared", str(keys), PASS)
        prepare_ = getattr(B, "prepare_workers", None)  # older fieldcal: each worker unlocks the key
        state = prepare_(dirs, opts) if prepare_ else B.batch_worker_state(opts)
        prepare = time.process_time() - t0
        per: list[dict] = []
        for d in dirs:
            acc.clear()
            t = time.process_time()
            r = B.run_one_for_batch(d, state)
            acc["campaign (all)"] = time.process_time() - t
            assert r.signature, r.message
            per.append(dict(acc))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rest = per[1:] or per
    keys_ = list(per[0])
    med = {k: 1000 * statistics.median(p.get(k, 0.0) for p in rest) for k in keys_}
    unc = sum(v for k, v in med.items() if k.startswith("run: uncertainty"))
    med["run: everything else"] = med["run (all)"] - unc
    print(json.dumps({"benchmark": "batch_worker_profile", "load_average": os.getloadavg(),
                      "campaigns": args.campaigns, "prepare_workers_ms": 1000 * prepare,
                      "first_campaign_ms": 1000 * per[0]["campaign (all)"],
                      "ms_cpu_per_campaign_median": dict(sorted(med.items()))}, indent=1))


if __name__ == "__main__":
    main()
