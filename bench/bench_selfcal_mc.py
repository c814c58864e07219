"""Benchmark: vectorised 4-station Monte Carlo and `layout optimize --criterion volume`.

Prints one JSON object. Targets: >= 1,000,000 calibrations per second in one process,
>= 10,000,000 per second split across the cores (--workers, default: all of them; each worker
draws from SeedSequence(seed).spawn(workers), so a seed reproduces its numbers for the same
worker count, docs/performance.md), and the volume optimisation under 30 s.

    python bench/bench_selfcal_mc.py [--trials 5000000] [--split-trials 50000000] [--workers N]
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


def bench_mc_split(trials: int, workers: int, repeats: int = 3) -> dict:
    """The split Monte Carlo as a whole (process start-up, draws, closed form, pooling)."""
    d_layout = lay.regular_tetrahedron(5000).datum
    d = np.array([np.linalg.norm(d_layout[a] - d_layout[b]) for a, b in sc.PAIRS_4])
    pr.mc_closed_form(d, 0.01, 200_000, None, seed=1, workers=workers)  # warm-up
    times, cpu = [], []
    for _ in range(repeats):
        c0 = os.times()
        t0 = time.perf_counter()
        mc = pr.mc_closed_form(d, 0.01, trials, None, seed=12345, workers=workers)
        times.append(time.perf_counter() - t0)
        c1 = os.times()  # the pool's workers are reaped by now: their CPU time is in children_*
        cpu.append(sum(c1[:4]) - sum(c0[:4]))
    again = pr.mc_closed_form(d, 0.01, 1_000_000, None, seed=7, workers=workers)
    same = pr.mc_closed_form(d, 0.01, 1_000_000, None, seed=7, workers=workers)
    best = min(times)
    per_cpu_s = trials / min(cpu)
    rigorous = np.sqrt(np.diag(pr.rigorous_closed_form(d, np.full(6, 0.01))))
    return {"trials": trials, "workers": workers, "best_s": best, "calibrations_per_second": trials / best,
            "cpu_s": min(cpu), "calibrations_per_cpu_second": per_cpu_s,
            "projected_per_second_on_idle_cores": per_cpu_s * workers,
            "includes": "forked workers, normal draws, closed form (eq. 4), moments pooled in worker order",
            "valid": mc.n_valid, "generator": mc.generator,
            "sigma_mm_vs_rigorous_max_rel": float(np.max(np.abs(np.sqrt(np.diag(mc.cov)) / rigorous - 1))),
            "reproducible_same_seed_and_workers": bool(np.array_equal(again.cov, same.cov)),
            "target_per_second": 10_000_000, "meets_target": trials / best >= 10_000_000}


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
    ap.add_argument("--split-trials", type=int, default=50_000_000)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--skip-optimize", action="store_true")
    args = ap.parse_args()
    print(json.dumps({
        "benchmark": "selfcal_mc",
        "python": platform.python_version(), "numpy": np.__version__,
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg(),
        "monte_carlo_4_station": bench_mc(args.trials),
        "monte_carlo_4_station_split": bench_mc_split(args.split_trials, args.workers),
        **({} if args.skip_optimize else {"layout_optimize_volume": bench_optimize()}),
    }))


if __name__ == "__main__":
    main()
