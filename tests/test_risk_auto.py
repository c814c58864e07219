"""Every tolerance states its risk, and every tolerance a recipe or campaign.yaml sets may be
``auto`` (docs/uncertainty.md §4): the seed campaign's stated probabilities against a plain
Monte Carlo of the very covariances its steps used; auto fit and consistency limits; auto
refused without an instrument model; the network adjustment's global test; self-calibration."""

import itertools
import json

import numpy as np
import pytest
import yaml

from fieldcal.app.campaigns import run
from fieldcal.cli import main
from fieldcal.core.selfcal import calibrate_records, residual_covariance
from fieldcal.procedure import risk
from tests.campaign_helpers import make_campaign, seed_site

N_BIG = 200_000
STATED = ("an honest campaign fails it with probability", "limit auto", "limits auto")


@pytest.fixture
def decisions(monkeypatch):
    """Every risk.decide of a run: (step id, keys, covariance, limits, info, the estimator's name)."""
    out = []
    orig = risk.decide

    def spy(ctx, step, keys, errors, estimator, check_number, share=1):
        got = {}

        def errors_kept():
            got["q"] = errors()
            return got["q"]

        def estimator_kept(cov):
            got["cov"] = cov
            return estimator(cov)

        limits, info = orig(ctx, step, keys, errors_kept, estimator_kept, check_number, share)
        if "cov" in got:
            out.append((step["id"], list(keys), got["cov"], limits, info, estimator.__name__))
        return limits, info

    monkeypatch.setattr(risk, "decide", spy)
    return out


def plain_probability(cov, keys, limits, n_names=None):
    """P(step fails) by a plain Monte Carlo of the statistics, written here independently."""
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    L = V * np.sqrt(np.clip(w, 0, None))
    y = np.random.default_rng(1).standard_normal((N_BIG, len(cov))) @ L.T
    if keys == ["rms_tol", "max_tol"]:
        e = y.reshape(N_BIG, -1, n_names, 3)
        norms = np.linalg.norm(e, axis=3)
        fails = (np.sqrt((norms ** 2).mean(axis=2)).max(axis=1) > limits[0]) | (norms.max(axis=(1, 2)) > limits[1])
    elif keys == ["mean_tol", "all_tol"]:
        k = 3 * n_names
        v = y[:, k:].reshape(N_BIG, -1, k)
        fails = (np.abs(y[:, :k]).max(axis=1) > limits[0]) | ((v.max(axis=1) - v.min(axis=1)).max(axis=1) > limits[1])
    else:
        fails = np.abs(y).max(axis=1) > limits[0]
    return float(fails.mean())


def test_the_seed_campaign_states_every_risk_as_a_plain_monte_carlo_finds_it(tmp_path, decisions):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    report = run(folder)
    # every numeric tolerance of every seed recipe states its risk in its step message
    tol_kinds = {"average", "check", "locate", "transfer", "consistency"}
    for s in report.steps:
        if s.kind in tol_kinds:
            assert any(w in s.message for w in STATED), (s.id, s.message)
    cc = [s for s in report.steps if s.kind == "consistency"][0]
    assert cc.message.count("inside fit (rms_tol 0.05 mm, max_tol 0.1 mm): an honest campaign") == 3
    assert "locate-out" in {s.id for s in report.steps if s.kind == "locate" and "probability" in s.message}
    keys = set(report.risk["tolerances"])
    assert {"consistency-check:consistency:multipoint:fit", "consistency-check:locate-out"} <= keys
    for sid, kk, cov, limits, info, _ in decisions:
        n = 4  # every seed fit and consistency check has 4 points
        p_big = plain_probability(cov, kk, limits, n)
        se = np.hypot(info["false_fail_se"], np.sqrt(max(p_big * (1 - p_big), 1e-12) / N_BIG))
        assert abs(info["false_fail"] - p_big) <= 4.5 * se + 2e-5, (sid, kk, info, p_big)
    assert len(decisions) == 14
    # a fresh run of the same campaign, the process's estimators forgotten, says the same
    risk._CACHE.clear()
    again = make_campaign(tmp_path, seed_site(seed=6), "again")
    assert run(again).risk == report.risk


def auto_site(**params):
    site = seed_site(seed=8)
    procs = [p.model_copy(update={"parameters": {**p.parameters, **params[p.run]}}) if p.run in params else p
             for p in site.procedures]
    return site.model_copy(update={"procedures": procs})


def test_auto_fit_and_consistency_limits_fail_one_percent_of_honest_campaigns(tmp_path, decisions):
    site = auto_site(**{"inner-field-multipoint": {"fit_rms_tol_mm": "auto", "fit_max_tol_mm": "auto"},
                        "inner-field-two-station": {"fit_rms_tol_mm": "auto 2%", "fit_max_tol_mm": 0.1},
                        "consistency-check": {"mean_tol_mm": "auto", "all_tol_mm": "auto",
                                              "fit_rms_tol_mm": "auto", "fit_max_tol_mm": "auto"}})
    report = run(make_campaign(tmp_path, site))
    msg = {(s.procedure, s.id): s.message for s in report.steps}
    assert "limits auto rms_tol = " in msg[("inner-field-multipoint", "locate-in")]
    assert "max_tol = " in msg[("inner-field-multipoint", "locate-in")]
    assert "the recipe's 0.05 / 0.1 mm would fail" in msg[("inner-field-multipoint", "locate-in")]
    assert "limit auto rms_tol = " in msg[("inner-field-two-station", "transfer-a-to-b")]
    assert "at 2 % false-fail for the step" in msg[("inner-field-two-station", "transfer-a-to-b")]
    assert "mean_tol and all_tol: limits auto mean_tol = " in msg[("consistency-check", "consistency")]
    tol = report.risk["tolerances"]
    # the consistency step makes 6 auto decisions (3 methods x means and inside fit): each is
    # solved for 1 - 0.99^(1/6) (Sidak), so the step as a whole states 1 %
    p_each = 1.0 - 0.99 ** (1.0 / 6.0)
    assert "(1 % for the step over its 6 auto decisions)" in msg[("consistency-check", "consistency")]
    for key, p in [("inner-field-multipoint:locate-in", 0.01), ("inner-field-two-station:transfer-a-to-b", 0.02),
                   ("consistency-check:consistency:multipoint", p_each),
                   ("consistency-check:consistency:two-station:fit", p_each)]:
        assert tol[key]["auto"] and abs(tol[key]["false_fail"] - p) < 1e-6, key
    cc = [v["false_fail"] for k, v in tol.items() if k.startswith("consistency-check:consistency:")]
    assert len(cc) == 6 and abs(risk.campaign_risk(cc) - 0.01) < 1e-6
    auto = [d for d in decisions if d[4]["auto"]]
    assert len(auto) == 1 + 1 + 1 + 6  # locate-in, transfer, locate-out; per method: means and fit
    for sid, kk, cov, limits, info, _ in auto:
        p_big = plain_probability(cov, kk, limits, 4)
        tol_p = 4.5 * (0.15 * info["target"] + np.sqrt(info["target"] / N_BIG))  # the radial estimator's error
        assert abs(p_big - info["target"]) <= tol_p, (sid, kk, limits, p_big)
    # each auto limit of a pair is the same multiple of its own (1 - p) quantile: both are used
    values = report.details["consistency-check"]["consistency"]
    for m, res in values["methods"].items():
        each = res["uncertainty"]["risk"]["false_fail_each"]
        assert 0.2 * p_each < each["mean_tol"] < p_each and 0.2 * p_each < each["all_tol"] < p_each, (m, each)
        assert res["mean_tol"] > 0 and res["all_tol"] > res["mean_tol"]


def test_auto_without_an_instrument_model_is_refused(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    path = folder / "campaign.yaml"
    data = yaml.safe_load(path.read_text())
    data["instrument"] = {"model": "Leica AT901", "serial": "392108"}
    data["procedures"][1].setdefault("parameters", {})["fit_rms_tol_mm"] = "auto"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["run", str(folder)]) == 2
    assert "rms_tol: auto needs the instrument's uncertainty model" in capsys.readouterr().err
    data["procedures"][1]["parameters"]["fit_rms_tol_mm"] = 0.05
    data["procedures"][4].setdefault("parameters", {})["all_tol_mm"] = "auto 0.5%"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["run", str(folder)]) == 2
    assert "all_tol: auto needs the instrument's uncertainty model" in capsys.readouterr().err


def test_auto_is_validated_where_the_recipe_takes_it(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    path = folder / "campaign.yaml"
    data = yaml.safe_load(path.read_text())
    data["procedures"][1].setdefault("parameters", {})["fit_max_tol_mm"] = "auto 70%"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["run", str(folder)]) == 2
    assert "between 0 and 50 %" in capsys.readouterr().err
    data["procedures"][1]["parameters"]["fit_max_tol_mm"] = "automatic"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["run", str(folder)]) == 2
    assert "or auto" in capsys.readouterr().err


def test_network_adjustment_global_test_counts_in_the_campaign_risk(tmp_path, capsys):
    from tests.test_network_recipe import _campaign

    folder, _ = _campaign(tmp_path)
    assert main(["run", str(folder), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    row = out["risk"]["tolerances"]["network-adjustment:adjust"]
    assert row["false_fail"] == 0.05 and row["tolerance"] == "global chi-square test (alpha)"
    assert abs(out["risk"]["campaign_false_fail"] - (1 - np.prod([1 - v["false_fail"] for v in
                                                                   out["risk"]["tolerances"].values()]))) < 1e-12
    step = next(s for s in out["steps"] if s["kind"] == "adjust")
    assert "an honest campaign fails it with probability 5.0 %" in step["message"]


def test_self_calibration_residual_risk_is_what_honest_tables_do():
    P = np.array([[0, 0, 0], [5000, 0, 0], [2500, 4330.127, 0], [2500, 1443.376, 4082.483], [1000, 3000, 2500.0]])
    names = [f"M{i + 1}" for i in range(5)]
    pairs = list(itertools.combinations(range(5), 2))
    sigma = 0.01
    rng = np.random.default_rng(4)

    def table():
        return [(names[a], names[b], float(np.linalg.norm(P[a] - P[b]) + rng.normal(scale=sigma)), sigma)
                for a, b in pairs for _ in range(2)]

    res = calibrate_records(table())
    est = risk._max_abs(residual_covariance(res))
    t = 0.02
    p, se = est.p([t])
    trials = [np.abs(calibrate_records(table()).residuals).max() > t for _ in range(600)]
    observed = float(np.mean(trials))
    assert 0.05 < p < 0.95
    assert abs(observed - p) < 4 * np.sqrt(p * (1 - p) / 600) + 4 * se, (observed, p)


@pytest.mark.parametrize("kind_file, old, new, error", [
    ("inner-field-multipoint", "rms_tol: $fit_rms_tol_mm", "rms_tol: auto", None),
    ("inner-field-two-station", "max_tol: $fit_max_tol_mm", "max_tol: auto 0.5%", None),
    ("consistency-check", "all_tol: $all_tol_mm", "all_tol: auto", None),
    ("station-self-calibration", "residual_tol: $residual_tol_mm", "residual_tol: auto 2%", None),
    ("inner-field-multipoint", "rms_tol: $fit_rms_tol_mm", "rms_tol: auto 60%", "between 0 and 50 %"),
    ("station-self-calibration", "sigma_d: $sigma_d_mm", "sigma_d: auto", "expected a number"),
    ("inner-field-multipoint", "rounds: $rounds", "rounds: auto", "expected an integer"),
])
def test_the_recipe_schema_takes_auto_where_it_works(tmp_path, kind_file, old, new, error):
    from fieldcal.errors import RecipeError
    from fieldcal.procedure.load import load_recipe
    from fieldcal.resources import data_dir

    src = (data_dir("procedures") / f"{kind_file}.yaml").read_text()
    assert old in src
    path = tmp_path / "r.yaml"
    path.write_text(src.replace(old, new))
    if error is None:
        load_recipe(path)
    else:
        with pytest.raises(RecipeError, match=error):
            load_recipe(path)


def test_self_calibration_step_states_its_risk_and_takes_auto(tmp_path, capsys):
    P = {"M1": [0, 0, 0], "M2": [5000, 0, 0], "M3": [2500, 4330.127, 0], "M4": [2500, 1443.376, 4082.483]}
    rng = np.random.default_rng(3)
    folder = tmp_path / "mlat"
    (folder / "exports").mkdir(parents=True)
    rows = ["from,to,distance,sigma"] + [
        f"{a},{b},{np.linalg.norm(np.subtract(P[a], P[b])) + rng.normal(scale=0.01):.5f},0.01"
        for a, b in itertools.combinations(P, 2) for _ in range(3)]
    (folder / "exports" / "d.csv").write_text("\n".join(rows) + "\n")
    head = "campaign: MLAT-1\nsite: lab\noperator: {id: x, name: X Y}\ninstrument: {model: LT, serial: '1'}\n"
    body = "procedures:\n  - run: station-self-calibration\n    stations:\n      SYS: {distances: exports/d.csv}\n"
    (folder / "campaign.yaml").write_text(head + body)
    assert main(["run", str(folder), "--json"]) in (0, 1)
    out = json.loads(capsys.readouterr().out)
    step = next(s for s in out["steps"] if s["kind"] == "selfcal")
    assert "an honest campaign fails it with probability" in step["message"]
    assert "station-self-calibration:calibrate" in out["risk"]["tolerances"]
    (folder / "campaign.yaml").write_text(head + body + "    parameters: {residual_tol_mm: auto}\n")
    assert main(["run", str(folder), "--json"]) in (0, 1)
    got = capsys.readouterr()
    out = json.loads(got.out or "{}")
    assert got.out, got.err
    step = next(s for s in out["steps"] if s["kind"] == "selfcal")
    assert "limit auto = " in step["message"] and "the recipe's 0.05 mm would fail" in step["message"]
    assert out["risk"]["tolerances"]["station-self-calibration:calibrate"]["false_fail"] == 0.01
