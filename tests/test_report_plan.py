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
