"""Decisions that state their risk: the false-fail probability a tolerance states matches how
often honest simulated campaigns fail it; auto limits; fieldcal simulate --runs; the demo."""

import json

import numpy as np

from fieldcal.app.simulated_runs import simulate_runs
from fieldcal.cli import main
from tests.campaign_helpers import seed_site


def external_only(**changes):
    site = seed_site(**changes)
    return site.model_copy(update={"procedures": site.procedures[:1],
                                   "stations": [s for s in site.stations if s.procedure == "external-field"]})


def test_a_fixed_tolerance_fails_as_often_as_it_says():
    # the seed's outer round tolerance, 0.05 mm, with this AT901-class tracker at 4-9 m
    res = simulate_runs(external_only(), 40, seed=100)
    row = res["steps"]["external-field:average-out"]
    p = row["stated_false_fail"]
    assert 0.05 < p < 0.6  # the seed's fixed number is a real risk here
    observed = 1 - row["pass_fraction"]
    assert abs(observed - p) < 3.5 * np.sqrt(p * (1 - p) / 40) + 0.01, (observed, p)


def test_auto_round_tolerance_and_simulate_runs_json(tmp_path, capsys):
    site = external_only(auto=True)
    path = tmp_path / "site.yaml"
    import yaml
    path.write_text(yaml.safe_dump(json.loads(site.model_dump_json()), sort_keys=False))
    assert main(["simulate", str(path), "--runs", "4", "--seed", "7", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["runs"] == 4 and res["seeds"] == [7, 10]
    row = res["steps"]["external-field:average-out"]
    assert abs(row["stated_false_fail"] - 0.01) < 1e-9 and 0 <= row["pass_fraction"] <= 1
    assert main(["simulate", str(path), "--runs", "2", "--out", str(tmp_path / "x")]) == 2


def test_the_demo_passes_as_often_as_it_says():
    site = seed_site(auto=True)
    res = simulate_runs(site, 8, seed=2000)
    assert res["campaigns_failed"] <= 1
    assert 0.0 < res["stated_campaign_false_fail"] < 0.10


def test_guarded_decision_rule_on_the_consistency_means(tmp_path):
    import yaml

    from fieldcal.app.campaigns import run
    from tests.campaign_helpers import make_campaign

    site = seed_site(seed=21)
    site = site.model_copy(update={"procedures": [p if p.run != "consistency-check" else
                                                  p.model_copy(update={"parameters": {"mean_tol_mm": 0.03}})
                                                  for p in site.procedures]})
    folder = make_campaign(tmp_path, site)
    simple = run(folder)
    assert simple.risk["decision_rule"] == "simple"
    data = yaml.safe_load((folder / "campaign.yaml").read_text())
    data["decision_rule"] = "guarded"
    (folder / "campaign.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    guarded = run(folder)
    assert guarded.risk["decision_rule"] == "guarded"
    from fieldcal.procedure.risk import GUARDED_NOT_HERE

    # the rule in force is printed with each result: the repeatability and fit statistics say
    # that the guard band is for the measured values, and they were not said so under simple
    for report, said in ((simple, False), (guarded, True)):
        rounds_and_fits = [s for s in report.steps if s.id.startswith(("average-", "locate-", "transfer-"))]
        assert rounds_and_fits
        assert all((GUARDED_NOT_HERE in s.message) is said for s in rounds_and_fits), \
            [(s.id, s.message) for s in rounds_and_fits]
    values = guarded.details["consistency-check"]["consistency"]
    assert "decision rule guarded (ISO 14253-1)" in values["rule"]
    for res in values["methods"].values():
        for row in res["points"].values():
            for d, U, dec in zip(row["abs_mean_diff"], row["U_mean_diff"], row["outcome_mean_axes"]):
                assert dec == ("pass" if d + U <= 0.03 else "fail" if d - U > 0.03 else "inconclusive")
    decisions = {dec for res in values["methods"].values() for row in res["points"].values()
                 for dec in row["outcome_mean_axes"]}
    assert "inconclusive" in decisions  # a 0.03 mm limit is within the uncertainty of these means
