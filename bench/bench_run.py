"""`fieldcal run` on the demo campaign and `fieldcal batch` of 100 demo-size campaigns.

Targets (issue 4): run <= 1.5 s wall including start-up; batch of 100 with --jobs 2 <= 60 s.
Prints one JSON object. Usage: python bench/bench_run.py [--campaigns 100] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def fieldcal_cmd() -> list[str]:
    exe = shutil.which("fieldcal", path=os.path.dirname(sys.executable))
    return [exe] if exe else [sys.executable, "-m", "fieldcal"]


def timed(cmd) -> tuple[float, int]:
    t0 = time.perf_counter()
    rc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
    return time.perf_counter() - t0, rc


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--campaigns", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    from fieldcal.resources import shipped
    from fieldcal.sim.site import load_site, simulate

    site = load_site(shipped("templates", "site-seed-hall.yaml"))
    tmp = Path(tempfile.mkdtemp(prefix="fieldcal-bench-"))
    fc = fieldcal_cmd()
    fresh, resumed = [], []
    for k in range(args.repeat):
        folder = simulate(site, tmp / f"run{k}")
        t, rc = timed(fc + ["run", str(folder)])
        fresh.append(t)
        t2, _ = timed(fc + ["run", str(folder)])
        resumed.append(t2)
    folders = [str(simulate(site.model_copy(update={"seed": 1000 + k}), tmp / f"b{k:03d}"))
               for k in range(args.campaigns)]
    t0 = time.perf_counter()
    proc = subprocess.run(fc + ["batch", *folders, "--jobs", "2", "--json"], capture_output=True, text=True)
    t_batch, rc_batch = time.perf_counter() - t0, proc.returncode
    outcomes: dict[str, int] = {}
    for c in json.loads(proc.stdout)["campaigns"]:
        outcomes[c["outcome"]] = outcomes.get(c["outcome"], 0) + 1
    result = {
        "benchmark": "run_and_batch",
        "run_demo_fresh_s": {"median": statistics.median(fresh), "max": max(fresh), "n": len(fresh)},
        "run_demo_resumed_s": {"median": statistics.median(resumed), "max": max(resumed)},
        "run_target_s": 1.5,
        "batch": {"campaigns": args.campaigns, "jobs": 2, "seconds": t_batch, "exit_code": rc_batch,
                  "outcomes": outcomes, "target_s": 60.0,
                  "note": "campaigns simulated with seeds 1000..; AT901-class noise fails some acceptances "
                          "(exit 1 is the expected result, not a crash)"},
        "steps_per_campaign": 33,
        "cpus": os.cpu_count(),
    }
    result["pass"] = result["run_demo_fresh_s"]["max"] <= 1.5 and t_batch <= 60.0
    shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
