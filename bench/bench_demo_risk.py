"""The demo's stated risk against its observed failure rate over many seeds (docs/uncertainty.md).

Runs the demo site (auto round tolerances) for --runs seeds and, for comparison, the same site
with the seed's fixed round tolerances. Prints one JSON object: per variant the campaigns
failed, the observed failure rate with its binomial sampling error, the mean stated campaign
risk, and the steps that failed. Usage: python bench/bench_demo_risk.py [--runs 100] [--seed 1000]
"""

from __future__ import annotations

import argparse
import json
import time

from fieldcal.app.simulated_runs import simulate_runs
from fieldcal.resources import shipped
from fieldcal.sim.site import load_site


def fixed(site):
    procs = [p.model_copy(update={"parameters": {k: v for k, v in p.parameters.items() if k != "round_tol_mm"}})
             for p in site.procedures]
    return site.model_copy(update={"procedures": procs})


def summary(res) -> dict:
    return {"runs": res["runs"], "seeds": res["seeds"], "campaigns_failed": res["campaigns_failed"],
            "observed_false_fail": res["observed_false_fail"], "sampling_error": res["sampling_error"],
            "stated_campaign_false_fail": res["stated_campaign_false_fail"],
            "steps_failing": {k: {"failed": v["fail"], "stated_false_fail": v["stated_false_fail"]}
                              for k, v in res["steps"].items() if v["fail"]}}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--no-fixed", action="store_true", help="skip the fixed-tolerance comparison")
    a = ap.parse_args()
    site = load_site(shipped("templates", "site-seed-hall.yaml"))
    t0 = time.perf_counter()
    out = {"auto": summary(simulate_runs(site, a.runs, a.seed))}
    if not a.no_fixed:
        out["fixed_seed_tolerances"] = summary(simulate_runs(fixed(site), a.runs, a.seed))
    out["seconds"] = round(time.perf_counter() - t0, 1)
    out["note"] = "the machine is shared and busy: seconds are inflated"
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
