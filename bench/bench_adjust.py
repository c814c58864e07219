"""Network adjustment speed and memory (docs/network.md; targets: 50 stations x 2,000 points,
8 stations per point = 16,000 shots = 48,000 observations: adjustment + statistics + all point
covariances <= 3 s and <= 0.5 GB; a 5 x 50 network as a CLI process <= 0.5 s).

Prints one JSON object. Each measurement runs in a fresh child process (its peak RSS is the
child's). Usage: python bench/bench_adjust.py [--repeat 3] [--blas-threads N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

CHILD = r"""
import json, resource, sys, time
from fieldcal.sim.network import simulate_network
from fieldcal.core.network import adjust, Options
net, _ = simulate_network(50, 2000, per_point=8, seed=1, kind=sys.argv[1])
t0 = time.perf_counter()
res = adjust(net, Options())          # solve, statistics of every observation, all point covariances
t = time.perf_counter() - t0
print(json.dumps({"seconds": t, "iterations": res.iterations, "sigma0": res.sigma0, "dof": res.dof,
                  "observations": 3 * len(net.shots), "removed": len(res.removed),
                  "points_with_cov": int(len(res.points_cov)),
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def large(kind: str, repeat: int, env: dict) -> dict:
    runs = []
    for _ in range(repeat):
        out = subprocess.run([sys.executable, "-c", CHILD, kind], capture_output=True, text=True, check=True, env=env)
        runs.append(json.loads(out.stdout))
    secs = [r["seconds"] for r in runs]
    best = runs[secs.index(min(secs))]
    return {**best, "median_seconds": statistics.median(secs), "min_seconds": min(secs),
            "max_peak_rss_mb": max(r["peak_rss_mb"] for r in runs), "n": repeat}


def cli(repeat: int, env: dict) -> dict:
    from fieldcal.sim.network import write_example

    folder = tempfile.mkdtemp(prefix="bench-adjust-")
    write_example(folder, seed=2, n_stations=5, n_points=50)
    cmd = [sys.executable, "-m", "fieldcal", "adjust", os.path.join(folder, "network.yaml"), "--json"]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False, env=env)
        times.append(time.perf_counter() - t0)
    return {"network": "5 stations x 50 points", "median_seconds": statistics.median(times),
            "min_seconds": min(times), "n": repeat}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--blas-threads", type=int, default=1,
                    help="OPENBLAS/OMP threads of the children (1 avoids oversubscription on a busy machine)")
    args = ap.parse_args()
    env = dict(os.environ)
    if args.blas_threads > 0:
        env.update(OPENBLAS_NUM_THREADS=str(args.blas_threads), OMP_NUM_THREADS=str(args.blas_threads))
    load_before = os.getloadavg()
    result = {
        "benchmark": "network_adjust",
        "large_6dof": large("6dof", args.repeat, env),
        "large_levelled": large("levelled", args.repeat, env),
        "cli_small": cli(max(5, args.repeat), env),
        "targets": {"large_seconds": 3.0, "large_mb": 512, "cli_small_seconds": 0.5},
        "blas_threads": args.blas_threads,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "cpus": os.cpu_count(),
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
