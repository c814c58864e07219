"""Planning a campaign: every procedure's recipe loaded, its parameters checked, its stations
matched to campaign.yaml, and the fields it uses published by an earlier procedure.

Campaign-wide parameters: the frame and point names must be the same in every procedure
(the inner fields are built in the frame outside). A procedure that does not set one of
SHARED takes the value an earlier procedure's entry in campaign.yaml gave it; two entries
that set different values are an error naming both lines.
"""

from __future__ import annotations

import pickle

from fieldcal.errors import RecipeError
from fieldcal.procedure import kinds
from fieldcal.procedure.load import (
    LoadedRecipe,
    check_semantics,
    load_recipe,
    parameter_values,
    resolve_path,
    resolved_steps,
)

SHARED = ("origin", "direction_points", "outer_ers", "inner_ers", "check_points")


def plan(campaign) -> list[tuple[LoadedRecipe, dict, list[dict]]]:
    """Load and check every procedure of the campaign: recipes, parameters, stations, fields."""
    out, published, seen = [], set(), set()
    shared: dict[str, tuple] = {}  # name -> (value, where it was set)
    for i, entry in enumerate(campaign.manifest.procedures):
        where = campaign.where("procedures", i, "run")
        try:
            loaded = load_recipe(resolve_path(entry.run, campaign.folder))
        except RecipeError as exc:
            if not exc.context:
                exc.context = where
            raise
        if loaded.name in seen:
            raise RecipeError(f"procedure {loaded.name!r} is listed twice", context=where)
        seen.add(loaded.name)
        overrides = dict(entry.parameters)
        for name in SHARED:
            if name not in loaded.recipe.parameters:
                continue
            if name in overrides:
                here = campaign.where("procedures", i, "parameters", name)
                if name in shared and shared[name][0] != overrides[name]:
                    raise RecipeError(
                        f"parameters: {name}: {overrides[name]!r} differs from {shared[name][0]!r} set at "
                        f"{shared[name][1]}", context=here,
                        hint="every procedure of a campaign works in one assembly frame with the same point names")
                shared.setdefault(name, (overrides[name], here))
            elif name in shared:
                overrides[name] = shared[name][0]
        params, steps = _checked(loaded, overrides, campaign.where("procedures", i, "parameters"))
        for st in entry.stations:
            if st not in loaded.recipe.stations:
                raise RecipeError(
                    f"station {st!r} is not a station of {loaded.name} ({', '.join(loaded.recipe.stations)})",
                    context=campaign.where("procedures", i, "stations", st))
        for k, s in enumerate(steps):
            kind = kinds.kind(s["kind"])
            for key, name in kind.fields_required(s):
                if name not in published:
                    raise RecipeError(
                        f"step '{s['id']}': {key}: {name!r} is not published by an earlier procedure",
                        context=loaded.where(k, key),
                        hint=f"campaign {campaign.where('procedures', i)}: list the procedure that publishes it first")
            published.update(kind.fields_published(s))
        out.append((loaded, params, steps))
    return out


# A recipe's checked parameters and resolved steps, kept per process by the loaded recipe
# (itself kept per file content: load.py) and the campaign's parameters for it: a batch
# worker plans every campaign twice (its run, its report) with the same recipes and mostly
# the same parameters (docs/performance.md). Kept pickled, so every plan gets its own copy.
_checked_cache: dict[tuple, tuple[LoadedRecipe, bytes]] = {}
_CHECKED_MAX = 64


def _checked(loaded: LoadedRecipe, overrides: dict, where: str) -> tuple[dict, list[dict]]:
    """parameter_values, check_semantics and resolved_steps of one procedure (errors are
    raised, never kept)."""
    try:
        key = (id(loaded), pickle.dumps(overrides, protocol=5))
    except Exception:  # noqa: BLE001 - a value pickle cannot take: not kept
        key = None
    hit = _checked_cache.get(key) if key is not None else None
    if hit is not None and hit[0] is loaded:
        return pickle.loads(hit[1])
    params = parameter_values(loaded, overrides, where)
    check_semantics(loaded, params)
    steps = resolved_steps(loaded, params)
    if key is not None:
        if len(_checked_cache) >= _CHECKED_MAX:
            _checked_cache.pop(next(iter(_checked_cache)))
        _checked_cache[key] = (loaded, pickle.dumps((params, steps), protocol=5))
    return params, steps
