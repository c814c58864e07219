"""Benchmark: vectorised 4-station Monte Carlo and `layout optimize --criterion volume`.

Prints one JSON object. Targets (issue 6): >= 1,000,000 calibrations per second, and the
volume optimisation under 30 s.

    python bench/bench_selfcal_mc.py [--trials 5000000]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import numpy as np

from fieldcal.core import layout as lay
from fieldcal.core import propagation as pr
from fieldcal.core import selfcal as sc

VOLUME = "1000,1000,1000,4000,4000,4000"


def bench_mc(trials: int, repeats: int = 3) -> dict:
    d_layout = lay.regular_tetrahedron(5000).datum
    d = np.array([np.linalg.norm(d_layout[a] - d_layout[b]) for a, b in sc.PAIRS_4])
    rng = np.random.default_rng(12345)
    pr.mc_closed_form(d, 0.01, 100_000, rng)          # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        mc = pr.mc_closed_form(d, 0.01, trials, rng)
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {"trials": trials, "best_s": best, "calibrations_per_second": trials / best,
            "includes": "normal draws, closed form (eq. 4), mean and covariance accumulation",
            "valid": mc.n_valid, "target_per_second": 1_000_000,
            "meets_target": trials / best >= 1_000_000}


def bench_optimize() -> dict:
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = ("import sys; from fieldcal.cli import main; "
            f"sys.exit(main(['layout', 'optimize', '--criterion', 'volume', '--volume', '{VOLUME}', "
            "'--seed', '1', '--json']))")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    out = {"command": f"fieldcal layout optimize --criterion volume --volume {VOLUME} --seed 1",
           "wall_s": wall, "exit_code": proc.returncode, "target_s": 30.0, "meets_target": wall < 30.0}
    if proc.returncode == 0:
        doc = json.loads(proc.stdout)
        out.update(value_mm=doc["value"], evaluations=doc["evaluations"])
    else:
        out["stderr"] = proc.stderr[-500:]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=5_000_000)
    args = ap.parse_args()
    print(json.dumps({
        "benchmark": "selfcal_mc",
        "python": platform.python_version(), "numpy": np.__version__,
        "cpus": os.cpu_count(),
        "monte_carlo_4_station": bench_mc(args.trials),
        "layout_optimize_volume": bench_optimize(),
    }))


if __name__ == "__main__":
    main()
