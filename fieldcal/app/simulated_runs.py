"""`fieldcal simulate SITE --runs N`: how often honest campaigns pass, step by step.

A planning answer (docs/uncertainty.md): the site is simulated N times with seeds S, S+1, ...
(noise drawn from its instrument model) and each campaign is run; per step the fraction that
passes (pass or warn) is set beside the false-fail probability the campaign itself states for
that step's tolerances, with the binomial sampling error of the observed fraction.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from fieldcal.app.campaigns import run
from fieldcal.errors import InputError
from fieldcal.sim.site import simulate

MAX_RUNS = 10000


def simulate_runs(site, runs: int, seed: int | None = None, on_run=None) -> dict:
    if not 1 <= runs <= MAX_RUNS:
        raise InputError(f"--runs {runs}: give 1 to {MAX_RUNS} runs")
    first = site.seed if seed is None else seed
    steps: dict[str, dict] = {}
    failed, stated = 0, []
    with tempfile.TemporaryDirectory(prefix="fieldcal-runs-") as tmp:
        for k in range(runs):
            folder = simulate(site.model_copy(update={"seed": first + k}), Path(tmp) / f"run{k}")
            report = run(folder)
            tol = report.risk.get("tolerances", {})
            for s in report.steps:
                key = f"{s.procedure}:{s.id}"
                row = steps.setdefault(key, {"kind": s.kind, "pass": 0, "warn": 0, "fail": 0, "error": 0,
                                             "stated": []})
                row[s.outcome] += 1
                p = [v["false_fail"] for t, v in tol.items() if t == key or t.startswith(key + ":")]
                if p:
                    row["stated"].append(1.0 - float(np.prod([1.0 - x for x in p])))
            if report.outcome in ("fail", "error"):
                failed += 1
            stated.append(report.risk.get("campaign_false_fail", float("nan")))
            if on_run:
                on_run(k + 1, first + k, report.outcome)
    out_steps = {}
    for key, row in steps.items():
        ok = (row["pass"] + row["warn"]) / runs
        out_steps[key] = {"kind": row["kind"], "pass_fraction": ok, "fail": row["fail"] + row["error"],
                          "sampling_error": float(np.sqrt(ok * (1 - ok) / runs)),
                          "stated_false_fail": float(np.mean(row["stated"])) if row["stated"] else None}
    fail_rate = failed / runs
    return {"site": site.campaign, "runs": runs, "seeds": [first, first + runs - 1], "steps": out_steps,
            "campaign_pass_fraction": 1 - fail_rate, "campaigns_failed": failed,
            "observed_false_fail": fail_rate,
            "sampling_error": float(np.sqrt(max(fail_rate * (1 - fail_rate), 1e-12) / runs)),
            "stated_campaign_false_fail": float(np.mean(stated)) if stated else None,
            "note": "honest campaigns: noise drawn from the site's instrument model; a step passes on pass or warn"}
