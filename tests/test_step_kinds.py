"""The step kind registry: a kind is one module plus one registry entry (docs/step-kinds.md).

A toy kind from the tests (tests/toy_kind.py, not shipped) is registered and run through the
recipe loader and the engine on a simulated campaign with known truth.
"""

from __future__ import annotations

import dataclasses
import json

import pytest
import yaml

from fieldcal.app import seedhall
from fieldcal.cli import main
from fieldcal.errors import RecipeError
from fieldcal.procedure import kinds
from fieldcal.procedure.load import load_recipe
from fieldcal.resources import data_dir
from fieldcal.sim.site import NoiseSpec
from tests import toy_kind
from tests.campaign_helpers import make_campaign, seed_site

SPACING = {"id": "spacing-tb", "kind": "spacing", "title": "TB1-TB2 spacing", "measure": "measure-out",
           "between": "$direction_points", "nominal": 5000.0, "tol": 0.01}


@pytest.fixture
def toy():
    kinds.register(toy_kind)
    yield toy_kind
    kinds.unregister("spacing")


def _campaign_with(tmp_path, step: dict, **site):
    """The simulated seed hall, its external-field recipe copied with ``step`` added."""
    folder = make_campaign(tmp_path, seed_site(**site))
    recipe = yaml.safe_load((data_dir("procedures") / "external-field.yaml").read_text())
    recipe["steps"].insert(3, step)
    (folder / "external-field.yaml").write_text(yaml.safe_dump(recipe, sort_keys=False))
    manifest = folder / "campaign.yaml"
    text = manifest.read_text()
    manifest.write_text(text.replace("- run: external-field\n", "- run: external-field.yaml\n", 1))
    return folder


def test_every_shipped_kind_is_one_registered_module():
    names = list(kinds.kinds())
    assert names == ["station", "level", "measure", "check", "frame", "locate", "transfer", "average",
                     "publish", "consistency", "distances", "selfcal", "adjust"]
    assert len(kinds.SHIPPED) == len(names)
    for k in kinds.kinds().values():
        assert k.module.__name__ == f"fieldcal.procedure.kinds.{k.name}"


def test_a_registered_toy_kind_loads_runs_and_is_reused(toy, tmp_path, capsys):
    folder = _campaign_with(tmp_path, SPACING, noise=NoiseSpec(model="none"))
    assert main(["run", str(folder), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    step = next(s for s in out["steps"] if s["id"] == "spacing-tb")
    truth = abs(seedhall.DIRECTION_POINTS_MM["TB2"][0] - seedhall.DIRECTION_POINTS_MM["TB1"][0])  # 5000 mm
    assert step["kind"] == "spacing" and step["outcome"] == "pass"
    assert f"TB1-TB2 {truth:.4f} mm" in step["message"]  # noise-free simulation: exact to 1e-4 mm
    assert main(["run", str(folder), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert all(s["reused"] for s in again["steps"])


def test_a_toy_kind_fails_its_tolerance(toy, tmp_path, capsys):
    folder = _campaign_with(tmp_path, dict(SPACING, nominal=5000.5), noise=NoiseSpec(model="none"))
    assert main(["run", str(folder), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert next(s for s in out["steps"] if s["id"] == "spacing-tb")["outcome"] == "fail"


@pytest.mark.parametrize("change, message", [
    ({"measure": "level-out"}, "'level-out' is a level step; expected measure"),
    ({"between": ["TB1", "ERS9"]}, "between: point(s) ERS9 are not measured by measure-out"),
    ({"between": ["TB1"]}, "between: expected two points"),
    ({"colour": "red"}, "colour: unknown key"),
])
def test_a_toy_kind_is_checked_by_the_loader(toy, tmp_path, change, message):
    folder = _campaign_with(tmp_path, dict(SPACING, **change), noise=NoiseSpec(model="none"))
    with pytest.raises(RecipeError) as exc:
        load_recipe(folder / "external-field.yaml")
    assert message in exc.value.message
    assert str(folder / "external-field.yaml") + ":" in exc.value.context  # file:line


def test_an_unregistered_kind_is_not_a_kind(tmp_path):
    folder = _campaign_with(tmp_path, SPACING, noise=NoiseSpec(model="none"))
    with pytest.raises(RecipeError) as exc:
        load_recipe(folder / "external-field.yaml")
    assert "kind: Input tag 'spacing'" in exc.value.message and "'selfcal'" in exc.value.message


def test_a_reused_publish_step_publishes_from_its_stored_output(tmp_path, capsys, monkeypatch):
    folder = make_campaign(tmp_path, seed_site(noise=NoiseSpec(model="none")))
    assert main(["run", str(folder), "--json"]) == 0
    first = json.loads(capsys.readouterr().out)

    def boom(ctx, step):
        raise AssertionError("a reused publish step was run again")

    monkeypatch.setitem(kinds._KINDS, "publish", dataclasses.replace(kinds.kind("publish"), run=boom))
    assert main(["run", str(folder), "--json"]) == 0
    second = json.loads(capsys.readouterr().out)
    assert all(s["reused"] for s in second["steps"])
    assert second["fields"] == first["fields"]


def test_a_kind_module_must_declare_its_own_tag():
    bad = type(toy_kind)("bad_kind")
    bad.KIND, bad.Step, bad.run = "other", toy_kind.Step, toy_kind.run
    with pytest.raises(TypeError):
        kinds.register(bad)


def test_registering_a_shipped_kind_module_again_lists_it_once():
    import importlib

    before = kinds.names()
    module = importlib.import_module("fieldcal.procedure.kinds.check")
    assert kinds.register(module).module is module
    assert kinds.names() == before and kinds.names().count("check") == 1
