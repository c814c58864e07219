"""`fieldcal batch --report --sign` of many demo-size campaigns against a minimal script.

Both sides do the same work on their own copies of the same simulated campaigns: fieldcal
as one `fieldcal batch DIR... --jobs J --report --sign KEY --meaning prepared` process; the
baseline (bench/minimal_campaign.py) as J processes at once, each taking its share of the
folders (one run per worker). Targets (docs/performance.md): >= 12 campaigns/s on 2 cores
and at most 1.5x the baseline's time. The baseline's numbers are checked against
fieldcal's store (fields, consistency, sigmas, auto and per-method limits, false-fail risks
in their standard errors, the campaign's risk, En, the methods' joint d2), its verdicts and
every step's outcome against fieldcal's, and a sample of fieldcal's reports with
`fieldcal verify --keyring --campaign`.

Prints one JSON object; on a loaded machine the wall times are inflated (see load_average).

    python bench/bench_batch.py [--campaigns 50] [--jobs 2] [--auto-all]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def fieldcal_cmd() -> list[str]:
    exe = shutil.which("fieldcal", path=os.path.dirname(sys.executable))
    return [exe] if exe else [sys.executable, "-m", "fieldcal"]


def agreement(minimal: list[dict], fc_campaigns: dict) -> dict:
    """How far the baseline is from fieldcal's store: fields and consistency (mm, absolute),
    sigmas, auto limits and each consistency method's limits (relative), false-fail risks
    (absolute, and in their combined standard error: both sides estimate them by the same
    estimators, seeded from their own covariance digest), the campaign's overall risk, En and
    the methods' joint d2; verdicts, every step's outcome and the set of stated tolerances
    (counts of campaigns that agree)."""
    import numpy as np

    from fieldcal.procedure.run import campaign_risk
    from fieldcal.store import Store

    w = dict.fromkeys(("fields_max_abs_diff_mm", "consistency_max_abs_diff_mm", "sigma_max_rel_diff",
                       "auto_limits_max_rel_diff", "auto_limits_max_diff_in_se", "method_limits_max_rel_diff",
                       "risk_max_abs_diff", "risk_max_diff_in_se", "campaign_risk_max_abs_diff", "en_max_abs_diff",
                       "agreement_d2_max_rel_diff"), 0.0)

    def worse(key, value):
        w[key] = max(w[key], float(value))

    verdicts_agree = steps_agree = keys_agree = 0
    disagree = []
    for m in minimal:
        fc_folder = fc_campaigns[Path(m["folder"]).name]
        with Store.open(Path(fc_folder["folder"]) / "fieldcal.db", create=False) as st:
            fields = st.fields()
            prov = {f: st.field_provenance(f) for f in fields}
            runs = {f"{r.procedure}:{r.step_id}": r for r in st.step_runs()}
        cons = runs["consistency-check:consistency"].result
        for f, pts in m["fields"].items():
            sig = prov[f]["uncertainty"]["points"]
            for n, v in pts.items():
                worse("fields_max_abs_diff_mm", np.abs(np.subtract(v, fields[f][n])).max())
                s = np.asarray(m["sigma"][f][n])
                worse("sigma_max_rel_diff", (np.abs(s - sig[n]["sigma"]) / s).max())
        for meth, pts in m["consistency"].items():
            for n, v in pts.items():
                ref = cons["methods"][meth]["points"][n]
                for k in ("mean_diff", "max_diff"):
                    worse("consistency_max_abs_diff_mm", np.abs(np.subtract(v[k], ref[k])).max())
                worse("en_max_abs_diff", np.abs(np.subtract(v["En"], ref["En"])).max())
        for k, d2 in m["agreement"].items():
            worse("agreement_d2_max_rel_diff", abs(d2 / cons["method_agreement"][k]["joint"]["d2"] - 1))
        cons_m = cons["methods"]

        def stored_result(key, runs=runs):
            """The step result (or the consistency method's) a PROCEDURE:STEP[:METHOD[:fit]] key names."""
            proc, sid, *meth = key.split(":")
            res = runs[f"{proc}:{sid}"].result
            return (res["methods"][meth[0]], meth[1:]) if meth else (res, [])

        for k, lims in m["limits"].items():  # the auto limits
            res, _ = stored_result(k)
            rel_se = lims.pop("rel_se")  # the script's; fieldcal's is about the same (the same estimator)
            for name, lim in lims.items():
                worse("auto_limits_max_rel_diff", abs(lim / res[name] - 1))
                worse("auto_limits_max_diff_in_se", abs(lim / res[name] - 1) / (np.sqrt(2) * rel_se))
        for meth, lims in m["method_limits"].items():  # every method's limits, auto or not
            for name, lim in lims.items():
                worse("method_limits_max_rel_diff", abs(lim / cons_m[meth][name] - 1))
        details: dict = {}
        for k, r in runs.items():
            proc, sid = k.split(":")
            details.setdefault(proc, {})[sid] = r.result
        fc_risk = campaign_risk(details)
        keys_agree += set(m["risks"]) == set(fc_risk["tolerances"])
        worse("campaign_risk_max_abs_diff", abs(m["campaign_risk"] - fc_risk["campaign_false_fail"]))
        for k, r in m["risks"].items():
            res, fit = stored_result(k)
            ref = res["fit_risk"] if fit else res["uncertainty"]["risk"] if k.count(":") == 2 else res["risk"]
            diff = abs(r["false_fail"] - ref["false_fail"])
            worse("risk_max_abs_diff", diff)
            se = float(np.hypot(r["se"], ref["false_fail_se"]))
            if diff > 0:
                worse("risk_max_diff_in_se", diff / se if se > 0 else np.inf)
        same_steps = m["steps"] == {k: r.outcome for k, r in runs.items()}
        steps_agree += same_steps
        verdicts_agree += m["verdict"] == fc_folder["outcome"]
        if not same_steps or m["verdict"] != fc_folder["outcome"]:
            disagree.append(Path(m["folder"]).name)
    return {**w, "verdicts_agree": verdicts_agree, "step_outcomes_agree": steps_agree,
            "risk_keys_agree": keys_agree,
            "campaigns": len(minimal), "disagreeing": disagree}


AUTO_ALL = {"inner-field-multipoint": {"fit_rms_tol_mm": "auto"},  # one of two limits auto
            "inner-field-two-station": {"fit_rms_tol_mm": "auto 2%", "fit_max_tol_mm": "auto 2%"},
            "consistency-check": {"round_tol_mm": "auto", "fit_rms_tol_mm": "auto", "fit_max_tol_mm": "auto",
                                  "mean_tol_mm": "auto 0.5%", "all_tol_mm": "auto 0.5%"}}


def all_auto(path: Path) -> None:
    """Make the campaign's tolerances auto (AUTO_ALL) beside the seed's auto round tolerances."""
    import yaml

    man = yaml.safe_load(path.read_text(encoding="utf-8"))
    for p in man["procedures"]:
        p["parameters"] = {**(p.get("parameters") or {}), **AUTO_ALL.get(p["run"], {})}
    path.write_text(yaml.safe_dump(man, sort_keys=False), encoding="utf-8")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--campaigns", type=int, default=50)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--verify-sample", type=int, default=3)
    ap.add_argument("--auto-all", action="store_true",
                    help="every tolerance auto (the fits' and the consistency check's too, some at 0.5 or 2 %%)")
    args = ap.parse_args()
    from fieldcal.resources import shipped
    from fieldcal.sim.site import load_site, simulate

    tmp = Path(tempfile.mkdtemp(prefix="fieldcal-bench-batch-"))
    fc = fieldcal_cmd()
    env = dict(os.environ, FIELDCAL_PASSPHRASE="bench-batch-passphrase")
    try:
        site = load_site(shipped("templates", "site-seed-hall.yaml"))
        fc_dirs, min_dirs = [], []
        for k in range(args.campaigns):
            s = site.model_copy(update={"seed": 1000 + k})
            fc_dirs.append(str(simulate(s, tmp / "fieldcal" / f"c{k:03d}")))
            min_dirs.append(str(simulate(s, tmp / "minimal" / f"c{k:03d}")))
            if args.auto_all:
                for d in (fc_dirs[-1], min_dirs[-1]):
                    all_auto(Path(d) / "campaign.yaml")
        keys = tmp / "keys"
        subprocess.run(fc + ["keys", "new", "--id", "bench", "--name", "Bench Signer", "--dir", str(keys)],
                       env=env, check=True, capture_output=True)
        ring = tmp / "ring.yaml"
        ring.write_bytes(subprocess.run(fc + ["keys", "export", "bench", "--dir", str(keys)], check=True,
                                        capture_output=True).stdout)
        load_before = os.getloadavg()

        c0 = os.times()
        t0 = time.perf_counter()
        proc = subprocess.run(fc + ["batch", *fc_dirs, "--jobs", str(args.jobs), "--report", "--sign", "bench",
                                    "--meaning", "prepared", "--key-dir", str(keys), "--json"],
                              capture_output=True, text=True, env=env)
        t_fc = time.perf_counter() - t0
        c1 = os.times()
        cpu_fc = c1.children_user + c1.children_system - c0.children_user - c0.children_system
        doc = json.loads(proc.stdout)
        outcomes: dict[str, int] = {}
        for c in doc["campaigns"]:
            outcomes[c["outcome"]] = outcomes.get(c["outcome"], 0) + 1

        shares = [min_dirs[j::args.jobs] for j in range(args.jobs)]
        t0 = time.perf_counter()
        # BLAS threads capped as fieldcal caps its own (fieldcal/cli/__init__.py): uncapped, they
        # spin on the script's 3x3 algebra: it took twice the CPU (the user may still set them)
        blas1 = {v: os.environ.get(v, "1") for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
        procs = [subprocess.Popen([sys.executable, str(HERE / "minimal_campaign.py"), *share],
                                  stdout=subprocess.PIPE, text=True, env=dict(os.environ, **blas1))
                 for share in shares if share]
        outs = [p.communicate()[0] for p in procs]
        t_min = time.perf_counter() - t0
        c2 = os.times()
        cpu_min = c2.children_user + c2.children_system - c1.children_user - c1.children_system
        minimal = [c for o in outs for c in json.loads(o)["campaigns"]]

        by_name = {Path(c["folder"]).name: c for c in doc["campaigns"]}
        verified = []
        for c in doc["campaigns"][:args.verify_sample]:
            v = subprocess.run(fc + ["verify", c["report"], "--keyring", str(ring), "--campaign", c["folder"],
                                     "--json"], capture_output=True, text=True)
            verified.append(v.returncode == 0 and json.loads(v.stdout)["valid"])
        result = {
            "benchmark": "batch_report_sign", "cpus": os.cpu_count(), "load_average_before": load_before,
            "load_average_after": os.getloadavg(), "campaigns": args.campaigns, "jobs": args.jobs,
            "auto_all": args.auto_all,
            "fieldcal": {"command": f"fieldcal batch DIR... --jobs {args.jobs} --report --sign KEY --meaning prepared",
                         "seconds": t_fc, "campaigns_per_second": args.campaigns / t_fc,
                         "cpu_s": cpu_fc, "cpu_ms_per_campaign": 1000 * cpu_fc / args.campaigns,
                         "exit_code": proc.returncode, "outcomes": outcomes,
                         "reports_signed": sum(1 for c in doc["campaigns"] if c.get("signature")),
                         "sample_verified": verified},
            "minimal_script": {"command": f"python bench/minimal_campaign.py DIR... (x{len(procs)} at once)",
                               "seconds": t_min, "campaigns_per_second": args.campaigns / t_min,
                               "cpu_s": cpu_min, "cpu_ms_per_campaign": 1000 * cpu_min / args.campaigns},
            "ratio_fieldcal_to_minimal": t_fc / t_min,
            "cpu_ratio_fieldcal_to_minimal": cpu_fc / cpu_min,
            "agreement": agreement(minimal, by_name),
            "targets": {"campaigns_per_second": 12.0, "ratio_max": 1.5},
        }
        result["meets_target"] = (result["fieldcal"]["campaigns_per_second"] >= 12.0
                                  and result["ratio_fieldcal_to_minimal"] <= 1.5)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
