"""The report loads a campaign's plan with the run's own loader (procedure/plan.py), so its
steps carry the parameters the run used (campaign-wide ones shared) and it refuses what the
run refuses."""

import copy

import pytest
import yaml

from fieldcal.cli import main
from fieldcal.errors import RecipeError
from fieldcal.report.data import gather
from tests.campaign_helpers import make_campaign, seed_site


def test_report_steps_carry_the_shared_origin_and_refuse_a_contradiction(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    manifest = folder / "campaign.yaml"
    data = yaml.safe_load(manifest.read_text())
    data["procedures"][0]["parameters"]["origin"] = [4000.0, 0.0, 5000.0]  # set for external-field only
    manifest.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["run", str(folder)]) == 0
    capsys.readouterr()
    origins = {(s.procedure, s.id): s.spec["origin"] for s in gather(folder).steps if "origin" in s.spec}
    assert len({p for p, _ in origins}) >= 2  # several procedures build a frame from the origin
    assert all(o == [4000.0, 0.0, 5000.0] for o in origins.values()), origins
    data["procedures"].append(copy.deepcopy(data["procedures"][1]))  # a procedure listed twice
    # (a copy: the same object twice would be written as a YAML alias, which fieldcal refuses)
    manifest.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(RecipeError) as exc:
        gather(folder)
    assert "is listed twice" in exc.value.message


def test_a_plan_kept_per_process_is_a_fresh_copy_each_time(tmp_path):
    """plan() keeps each recipe's checked parameters and resolved steps per process: a second
    plan of the same campaign is equal to the first and shares nothing with it."""
    from fieldcal.campaign.manifest import load_campaign
    from fieldcal.procedure import plan as plan_mod

    folder = make_campaign(tmp_path / "c", seed_site())
    first = plan_mod.plan(load_campaign(folder))
    assert plan_mod._checked_cache
    second = plan_mod.plan(load_campaign(folder))
    assert [(a[0], a[1], a[2]) for a in first] == [(b[0], b[1], b[2]) for b in second]
    first[0][2][0]["id"] = "changed"  # whatever a caller does to its copy
    first[0][1].clear()
    third = plan_mod.plan(load_campaign(folder))
    assert third[0][2][0]["id"] == second[0][2][0]["id"] != "changed"
    assert third[0][1] == second[0][1] != {}
    plan_mod._checked_cache.clear()
    assert [(a[1], a[2]) for a in plan_mod.plan(load_campaign(folder))] == [(b[1], b[2]) for b in second]
