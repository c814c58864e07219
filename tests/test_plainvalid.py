"""The plain check of campaign.yaml and recipes agrees with pydantic (fieldcal/plainvalid.py).

Whatever the plain check accepts, pydantic accepts with the same values (types included);
whatever else it leaves to pydantic, whose errors are unchanged. Shipped recipes and the
template's campaign take the plain path."""

from __future__ import annotations

import copy
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from fieldcal import plainvalid, yamlfile
from fieldcal.campaign.manifest import Manifest
from fieldcal.procedure.load import _plain_recipe
from fieldcal.procedure.schema import recipe_model
from fieldcal.resources import data_dir, shipped

RECIPES = sorted(data_dir("procedures").glob("*.yaml"))
MANIFEST = {
    "campaign": "HULL-3", "site": "bay 2", "operator": {"id": "jqi", "name": "Jane"},
    "instrument": {"model": "Leica AT901", "serial": 392108, "sigma_d_mm": 0.005, "sigma_hz_arcsec": 1},
    "procedures": [
        {"run": "external-field", "parameters": {"origin": [3000, 0, 5000.0], "rounds": 3},
         "stations": {"OUT": {"levelled": True, "exports": ["exports/a.txt"], "format": "sa",
                              "rename": {"Point 1": "ERS1"}, "units": "mm"},
                      "B": {"level": {"up": [0.0001, 0.0002, 1.0]}, "exports": []},
                      "C": {"level": {"tilt_x": 0.01, "tilt_y": -0.004, "unit": "mrad"},
                            "instrument": {"sigma_d_mm": 0.01, "serial": "X1"}}}}],
    "allow_outside": False, "decision_rule": "guarded", "report": {"template": "x.yaml"},
}

# values a mutation puts in: every JSON type, numbers as text, bools, big ints, nan, bad shapes
VALUES = st.sampled_from([
    None, True, False, 0, 1, 3, -2, 2**60, 10**400, 0.0, 1.5, -0.25, math.inf, math.nan, "", "x", "ERS1",
    "1.5", "3", "$rounds", "auto", "mm", "mrad", "sa", "guarded", "a\n", "ab-1", "Ab", "external",
    "measure", "locate", "station", "average", "selfcal",
    [], [1, 2, 3], [0.0, 0.0, 1.0], [1.0, 2.0], ["ERS1", "ERS2"], ["a", 1], [None], {}, {"a": 1}, {"x": "y"},
    {1: "a"}, {"up": [0, 0, 1]}, {"tilt_x": 1.0, "tilt_y": 2.0, "unit": "deg"}, {"id": "a", "name": "b"},
]).map(copy.deepcopy)


def paths(obj, here=()):
    """Every container in ``obj`` with its path."""
    out = [here] if isinstance(obj, (dict, list)) else []
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        out += paths(v, here + (k,))
    return out


def at(obj, path):
    for k in path:
        obj = obj[k]
    return obj


@st.composite
def mutated(draw, base):
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        where = at(data, draw(st.sampled_from(paths(data))))
        keys = list(where) if isinstance(where, dict) else list(range(len(where)))
        op = draw(st.sampled_from(["set", "drop", "add"] if keys else ["add"]))
        if op == "add":
            if isinstance(where, dict):
                where[draw(st.sampled_from(["extra", "id", "kind", "level", "min", "choices", 7]))] = draw(VALUES)
            else:
                where.append(draw(VALUES))
        else:
            k = draw(st.sampled_from(keys))
            if op == "drop":
                del where[k]
            else:
                where[k] = draw(VALUES)
    return data


def typed(v):
    """A value with the type of every part, so that 1 and 1.0 (and True) differ; nan equals nan."""
    if isinstance(v, dict):
        return {k: typed(x) for k, x in v.items()}
    if isinstance(v, list):
        return [typed(x) for x in v]
    if isinstance(v, float) and math.isnan(v):
        return ("float", "nan")
    return (type(v).__name__, v)


def agrees(model, data, plain=None) -> bool:
    """plainvalid and pydantic agree on ``data``; True when the plain check took it.
    ``plain(data)`` is the plain check (default: plainvalid.validate on ``model``)."""
    fast = plain(data) if plain else plainvalid.validate(model, data)
    try:
        slow = model.model_validate(data)
    except ValidationError:
        slow = None
    if fast is None:
        return False
    assert slow is not None, f"plain check accepted what pydantic refuses: {data!r}"
    assert typed(plainvalid.dump(fast)) == typed(slow.model_dump())
    assert typed(plainvalid.dump(slow)) == typed(slow.model_dump())
    assert fast.model_fields_set == slow.model_fields_set
    return True


def recipe_data(path):
    data, _, _ = yamlfile.load_bytes(path.read_bytes(), str(path))
    return data


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.stem)
def test_every_shipped_recipe_takes_the_plain_path_with_pydantics_values(path):
    assert agrees(recipe_model(), recipe_data(path))
    # as load_recipe checks it: with the Recipe model of the kinds the recipe names
    assert agrees(recipe_model(), recipe_data(path), _plain_recipe)


def test_campaigns_take_the_plain_path_with_pydantics_values():
    assert agrees(Manifest, MANIFEST)
    data, _, _ = yamlfile.load_bytes(shipped("templates", "campaign.yaml").read_bytes(), "campaign.yaml")
    assert agrees(Manifest, data)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_a_mutated_campaign_is_judged_as_pydantic_judges_it(data):
    agrees(Manifest, data.draw(mutated(MANIFEST)))


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_a_mutated_recipe_is_judged_as_pydantic_judges_it(data):
    base = recipe_data(data.draw(st.sampled_from(RECIPES)))
    edited = data.draw(mutated(base))
    agrees(recipe_model(), edited)
    agrees(recipe_model(), edited, lambda d: _plain_recipe(d) if isinstance(d, dict) else None)


def test_what_is_not_plain_goes_to_pydantic():
    for bad in ({**MANIFEST, "decision_rule": "lenient"}, {**MANIFEST, "extra": 1},
                {k: v for k, v in MANIFEST.items() if k != "operator"}, {**MANIFEST, "allow_outside": "yes"},
                {**MANIFEST, "procedures": [{**MANIFEST["procedures"][0], "stations": {"A": {
                    "level": {"up": [0.5, 0.0, 0.5]}}}}]}):  # 45 deg: the model validator refuses it
        assert plainvalid.validate(Manifest, bad) is None


def test_a_fresh_run_of_the_seed_methods_builds_no_validator_and_imports_only_its_kinds(tmp_path):
    # start-up (docs/startup-and-import.md): no timings here, what is imported and built
    import json
    import os
    import subprocess
    import sys

    from tests.campaign_helpers import make_campaign, seed_site

    folder = make_campaign(tmp_path, seed_site(seed=3))
    code = ("import io, json, sys, contextlib\nfrom pydantic import BaseModel\nfrom fieldcal.cli import main\n"
            f"with contextlib.redirect_stdout(io.StringIO()):\n    rc = main(['run', {str(folder)!r}, '--json'])\n"
            "def subs(c):\n    for s in c.__subclasses__():\n        yield s\n        yield from subs(s)\n"
            "built = sorted(s.__qualname__ for s in subs(BaseModel) if s.__module__.startswith('fieldcal') "
            "and s.__pydantic_complete__)\n"
            "print(json.dumps({'rc': rc, 'built': built, 'modules': sorted(sys.modules)}))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env=dict(os.environ))
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["rc"] in (0, 1) and out["built"] == []
    kinds = {m.rsplit(".", 1)[1] for m in out["modules"] if m.startswith("fieldcal.procedure.kinds.")}
    assert {"measure", "locate", "consistency"} <= kinds and not kinds & {"selfcal", "adjust", "distances"}
    assert "numpy.ma" not in out["modules"]
