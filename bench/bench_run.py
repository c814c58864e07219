"""`fieldcal run` at demo size and at scale, `verify` on the demo, `fieldcal batch` of many.

Whole commands as processes (start-up included). Targets (docs/performance.md):
- fresh `run` of the demo campaign <= 0.35 s; `verify REPORT --keyring` <= 0.15 s;
- `run` linear in the observations: about 1,000 points per station x 3 rounds (about 21,000
  observations) <= 5 s, about 10,000 points per station (about 210,000 observations) <= 60 s;
- `batch` of N demo-size campaigns with --jobs 2 (the older target: 100 in <= 60 s).

Big campaigns come from bench/bigsite.py (`fieldcal simulate` of a scaled seed hall). Prints
one JSON object; on a loaded machine the times are inflated: ``cpu_s`` (the command's own
CPU time, children included) is reported beside the wall time for that reason.

    python bench/bench_run.py [--repeat 5] [--scale 100,1000,10000] [--campaigns 100]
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

sys.path.insert(0, str(Path(__file__).resolve().parent))


def fieldcal_cmd() -> list[str]:
    exe = shutil.which("fieldcal", path=os.path.dirname(sys.executable))
    return [exe] if exe else [sys.executable, "-m", "fieldcal"]


def timed(cmd, env=None) -> dict:
    """Wall and CPU seconds of one whole command (the CPU of its children included)."""
    c0 = os.times()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - t0
    c1 = os.times()
    return {"wall_s": wall, "cpu_s": (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system),
            "rc": proc.returncode, "stdout": proc.stdout}


def stats(runs: list[dict]) -> dict:
    w = [r["wall_s"] for r in runs]
    return {"median_s": statistics.median(w), "max_s": max(w), "min_s": min(w),
            "cpu_median_s": statistics.median(r["cpu_s"] for r in runs), "n": len(runs),
            "exit_codes": sorted({r["rc"] for r in runs})}


def demo(tmp: Path, fc: list[str], repeat: int) -> dict:
    from fieldcal.resources import shipped
    from fieldcal.sim.site import load_site, simulate

    site = load_site(shipped("templates", "site-seed-hall.yaml"))
    fresh, resumed = [], []
    folder = None
    for k in range(repeat):
        folder = simulate(site, tmp / f"demo{k}")
        fresh.append(timed(fc + ["run", str(folder)]))
        resumed.append(timed(fc + ["run", str(folder)]))
    env = dict(os.environ, FIELDCAL_PASSPHRASE="bench-passphrase")
    keys = tmp / "keys"
    subprocess.run(fc + ["keys", "new", "--id", "bench", "--name", "Bench", "--dir", str(keys)], env=env,
                   check=True, capture_output=True)
    ring = tmp / "ring.yaml"
    ring.write_bytes(subprocess.run(fc + ["keys", "export", "bench", "--dir", str(keys)], check=True,
                                    capture_output=True).stdout)
    rep = timed(fc + ["report", str(folder), "--sign", "bench", "--meaning", "prepared", "--key-dir", str(keys),
                      "--json"], env=env)
    report = json.loads(rep["stdout"])["report"]
    verify = [timed(fc + ["verify", report, "--keyring", str(ring)]) for _ in range(repeat)]
    cverify = [timed(fc + ["campaign", "verify", str(folder)]) for _ in range(repeat)]
    out = {"run_fresh": stats(fresh), "run_resumed": stats(resumed), "report_sign": stats([rep]),
           "verify_report": stats(verify), "campaign_verify": stats(cverify),
           "targets_s": {"run_fresh": 0.35, "verify_report": 0.15}}
    out["pass"] = out["run_fresh"]["median_s"] <= 0.35 and out["verify_report"]["median_s"] <= 0.15
    return out


def scaled(tmp: Path, fc: list[str], points_per_station: int) -> dict:
    from bigsite import big_site

    from fieldcal.sim.site import simulate

    folder = simulate(big_site(points_per_station), tmp / f"big{points_per_station}")
    r = timed(fc + ["run", str(folder)])
    v = json.loads(subprocess.run(fc + ["campaign", "verify", str(folder), "--json"], capture_output=True,
                                  check=True).stdout)
    n = v["observations"]
    return {"points_per_station": points_per_station, "observations": n, "wall_s": r["wall_s"],
            "cpu_s": r["cpu_s"], "exit_code": r["rc"], "us_per_observation_cpu": 1e6 * r["cpu_s"] / n,
            "note": "exit 1 = an acceptance failed on the simulated noise (a result, not a crash)"}


def batch(tmp: Path, fc: list[str], campaigns: int) -> dict:
    from fieldcal.resources import shipped
    from fieldcal.sim.site import load_site, simulate

    site = load_site(shipped("templates", "site-seed-hall.yaml"))
    folders = [str(simulate(site.model_copy(update={"seed": 1000 + k}), tmp / f"b{k:03d}"))
               for k in range(campaigns)]
    t0 = time.perf_counter()
    proc = subprocess.run(fc + ["batch", *folders, "--jobs", "2", "--json"], capture_output=True, text=True)
    t_batch, rc_batch = time.perf_counter() - t0, proc.returncode
    outcomes: dict[str, int] = {}
    for c in json.loads(proc.stdout)["campaigns"]:
        outcomes[c["outcome"]] = outcomes.get(c["outcome"], 0) + 1
    return {"campaigns": campaigns, "jobs": 2, "seconds": t_batch, "exit_code": rc_batch,
            "outcomes": outcomes, "target_s": 60.0 * campaigns / 100,
            "note": "campaigns simulated with seeds 1000..; AT901-class noise fails some acceptances "
                    "(exit 1 is the expected result, not a crash)"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--scale", default="100,1000,10000", help="points per station of the scaled runs ('' = none)")
    ap.add_argument("--campaigns", type=int, default=100, help="batch size (0 = no batch)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="fieldcal-bench-"))
    fc = fieldcal_cmd()
    try:
        result = {"benchmark": "run", "cpus": os.cpu_count(), "load_average_before": os.getloadavg(),
                  "demo": demo(tmp, fc, args.repeat)}
        runs = [scaled(tmp, fc, int(p)) for p in args.scale.split(",") if p.strip()]
        if runs:
            base = runs[0]
            for r in runs:
                r["cpu_per_observation_vs_smallest"] = r["us_per_observation_cpu"] / base["us_per_observation_cpu"]
            targets = {1000: 5.0, 10000: 60.0}
            for r in runs:
                if r["points_per_station"] in targets:
                    r["target_s"] = targets[r["points_per_station"]]
                    r["meets_target"] = r["wall_s"] <= r["target_s"]
        result["scaled_runs"] = runs
        if args.campaigns:
            result["batch"] = batch(tmp, fc, args.campaigns)
        result["load_average_after"] = os.getloadavg()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
