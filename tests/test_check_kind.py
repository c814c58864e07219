"""The ``check`` step kind: the repeatability of a measure step's rounds (station frame, mm),
judged pass/warn/fail on its tolerance (docs/methods.md §2, docs/step-kinds.md).

Known truth: the largest |round - mean of the rounds| per point and axis, computed here from the
observations the store holds, independently of the kind's code.
"""

from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest
import yaml

from fieldcal.cli import main
from fieldcal.errors import RecipeError
from fieldcal.procedure import kinds
from fieldcal.procedure.load import load_recipe
from fieldcal.resources import data_dir
from fieldcal.sim.site import NoiseSpec
from fieldcal.store import Store
from tests.campaign_helpers import make_campaign, seed_site

PROC = "external-field.yaml"


def external_only(tmp_path, name: str, tol, **site):
    """The simulated seed hall with only its external field, the recipe given a check step."""
    folder = make_campaign(tmp_path, seed_site(**site), name)
    recipe = yaml.safe_load((data_dir("procedures") / "external-field.yaml").read_text())
    recipe["steps"].insert(3, {"id": "check-out", "kind": "check", "title": "Round repeatability outside",
                               "measure": "measure-out", "tol": tol})
    (folder / PROC).write_text(yaml.safe_dump(recipe, sort_keys=False))
    manifest = yaml.safe_load((folder / "campaign.yaml").read_text())
    manifest["procedures"] = [dict(manifest["procedures"][0], run=PROC)]
    (folder / "campaign.yaml").write_text(yaml.safe_dump(manifest, sort_keys=False))
    return folder


def run_json(capsys, folder) -> tuple[int, dict]:
    rc = main(["run", str(folder), "--json"])
    return rc, json.loads(capsys.readouterr().out)


def step_of(out: dict) -> dict:
    return next(s for s in out["steps"] if s["id"] == "check-out")


def repeatability_from_store(folder) -> dict:
    """{point: (3,) largest |x - mean| over the rounds, mm} from the stored observations."""
    by_point = defaultdict(list)
    with Store.open(folder / "fieldcal.db") as st:
        for o in st.observations(procedure="external-field", station="OUT"):
            by_point[o.point].append([o.x, o.y, o.z])
    return {p: np.abs(np.array(v) - np.mean(v, axis=0)).max(axis=0) for p, v in by_point.items()}


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """A noisy external field (AT901 model) run once with a loose tolerance:
    (folder, worst deviation, per-point truth, the stored values of the check step)."""
    tmp = tmp_path_factory.mktemp("check")
    folder = external_only(tmp, "loose", 10.0, seed=6)
    rc = main(["run", str(folder), "--json"])
    assert rc == 0
    truth = repeatability_from_store(folder)
    worst = max(float(v.max()) for v in truth.values())
    assert 1e-4 < worst < 0.05  # a tracker of the AT901 class over a few metres
    with Store.open(folder / "fieldcal.db") as st:
        values = st.latest_step("external-field", "check-out").result
    return folder, worst, truth, values


def test_check_measures_the_round_repeatability_of_the_store(noisy):
    folder, worst, truth, values = noisy
    assert sorted(values["max_dev"]) == sorted(truth)  # TB1, TB2, ERS1-ERS4
    for p, dev in truth.items():
        assert np.allclose(values["max_dev"][p], dev, rtol=0, atol=1e-12), p
    assert values["tol"] == 10.0


@pytest.mark.parametrize("factor, outcome, rc", [(1 / 0.9, "warn", 0), (1 / 1.5, "fail", 1), (2.0, "pass", 0)])
def test_check_judges_the_worst_deviation_on_its_tolerance(noisy, tmp_path, capsys, factor, outcome, rc):
    _, worst, _, _ = noisy
    tol = round(worst * factor, 9)
    folder = external_only(tmp_path, "c", tol, seed=6)  # the same seed: the same observations
    got_rc, out = run_json(capsys, folder)
    step = step_of(out)
    assert (step["kind"], step["outcome"], got_rc) == ("check", outcome, rc)
    assert step["message"].startswith(f"round repeatability {worst:.4f} mm (tolerance {tol:.4g} mm")


def test_check_is_exactly_zero_without_noise_and_reused_on_a_rerun(tmp_path, capsys):
    folder = external_only(tmp_path, "exact", 0.001, noise=NoiseSpec(model="none"))
    rc, out = run_json(capsys, folder)
    step = step_of(out)
    assert rc == 0 and step["outcome"] == "pass"
    assert step["message"].startswith("round repeatability 0.0000 mm (tolerance 0.001 mm")
    rc, again = run_json(capsys, folder)
    assert rc == 0 and step_of(again)["reused"]


def test_check_names_a_measure_step(tmp_path):
    folder = external_only(tmp_path, "bad", 0.05, noise=NoiseSpec(model="none"))
    text = (folder / PROC).read_text().replace("measure: measure-out\n  tol:", "measure: level-out\n  tol:")
    (folder / PROC).write_text(text)
    with pytest.raises(RecipeError) as exc:
        load_recipe(folder / PROC)
    assert "'level-out' is a level step; expected measure" in exc.value.message
    assert str(folder / PROC) + ":" in exc.value.context


def test_check_states_its_decision_rule_for_the_report():
    what, tol1, tol2, rule = kinds.kind("check").rule({"tol": 0.05}, {"tol": 0.05})
    assert (what, tol1, tol2) == ("repeatability of the rounds per point and axis", 0.05, None)
    assert rule == "<= 0.05 mm passes; over 0.8 x 0.05 mm warns; over 0.05 mm fails"
