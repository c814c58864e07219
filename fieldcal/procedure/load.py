"""Load, resolve and check recipes: schema first (pydantic), then semantics.

Every error names ``file:line: step 'id': key: what is wrong``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import ValidationError

from fieldcal.errors import RecipeError
from fieldcal.procedure import yamlsrc
from fieldcal.procedure.schema import STEP_REFS, Recipe


@dataclass(frozen=True)
class LoadedRecipe:
    recipe: Recipe
    path: str
    sha256: str
    lines: dict = field(repr=False, compare=False)

    @property
    def name(self) -> str:
        return self.recipe.name

    def step_line(self, index: int, key: str | None = None) -> int | None:
        return yamlsrc.line_of(self.lines, ("steps", index) + ((key,) if key else ()))

    def where(self, index: int, key: str | None = None) -> str:
        line = self.step_line(index, key)
        return f"{self.path}:{line}" if line else self.path


def resolve_path(name_or_path: str, base_dir: Path | None = None) -> Path:
    """A shipped recipe name (``external-field``) or a path to a recipe file."""
    from fieldcal.resources import data_dir

    cand = Path(name_or_path)
    if base_dir is not None and not cand.is_absolute():
        rel = base_dir / cand
        if rel.is_file():
            return rel
    if cand.suffix in (".yaml", ".yml") and cand.is_file():
        return cand
    shipped = data_dir("procedures") / f"{name_or_path}.yaml"
    if shipped.is_file():
        return shipped
    have = ", ".join(sorted(p.stem for p in data_dir("procedures").glob("*.yaml")))
    raise RecipeError(f"no recipe {name_or_path!r}", hint=f"shipped recipes: {have}; or give a path to a .yaml file")


def load_recipe(path) -> LoadedRecipe:
    path = Path(path)
    data, lines = yamlsrc.load(path)
    if not isinstance(data, dict):
        raise RecipeError("a recipe is a YAML mapping (name, version, title, stations, steps)", context=f"{path}:1")
    try:
        recipe = Recipe.model_validate(data)
    except ValidationError as exc:
        raise _step_error(exc, str(path), lines, data) from None
    loaded = LoadedRecipe(recipe, str(path), hashlib.sha256(path.read_bytes()).hexdigest(), lines)
    check_semantics(loaded)
    return loaded


def _step_error(exc: ValidationError, name: str, lines: dict, data: dict) -> RecipeError:
    loc = exc.errors()[0]["loc"]
    what = ""
    if len(loc) >= 2 and loc[0] == "steps" and isinstance(loc[1], int):
        steps = data.get("steps") or []
        sid = steps[loc[1]].get("id", f"#{loc[1] + 1}") if loc[1] < len(steps) and isinstance(steps[loc[1]], dict) else f"#{loc[1] + 1}"
        what = f"step '{sid}': "
        # drop ('steps', i, <kind tag>) from the key shown
        err = exc.errors()[0]
        key_loc = [x for x in err["loc"][2:] if x not in _KIND_TAGS]
        line = yamlsrc.line_of(lines, ("steps", loc[1]) + tuple(key_loc))
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        key = ".".join(str(x) for x in key_loc) or "kind"
        return RecipeError(f"{what}{key}: {msg}", context=f"{name}:{line}" if line else name)
    return yamlsrc.pydantic_error(exc, name, lines)


_KIND_TAGS = {"station", "level", "measure", "check", "frame", "locate", "transfer", "average", "publish",
              "consistency", "distances", "selfcal"}


def resolve_value(value, params: dict, where: str, key: str):
    """Substitute ``$name`` parameter references; a list parameter inside a list is spliced."""
    if isinstance(value, str) and value.startswith("$"):
        name, _, index = value[1:].partition("[")
        if name not in params:
            raise RecipeError(f"{key}: no parameter named {name!r}", context=where)
        if not index:
            return params[name]
        try:
            return params[name][int(index.rstrip("]"))]
        except (ValueError, IndexError, TypeError, KeyError):
            raise RecipeError(f"{key}: {value!r} does not index parameter {name!r}", context=where) from None
    if isinstance(value, list):
        out = []
        for item in value:
            v = resolve_value(item, params, where, key)
            if isinstance(item, str) and item.startswith("$") and "[" not in item and isinstance(v, list):
                out.extend(v)
            else:
                out.append(v)
        return out
    return value


def parameter_values(loaded: LoadedRecipe, overrides: dict | None = None, where: str = "") -> dict:
    params = {k: p.default for k, p in loaded.recipe.parameters.items()}
    for k, v in (overrides or {}).items():
        if k not in params:
            raise RecipeError(
                f"parameters: {k!r} is not a parameter of {loaded.name}",
                context=where or loaded.path,
                hint=f"its parameters: {', '.join(sorted(params))}",
            )
        params[k] = v
    return params


def resolved_steps(loaded: LoadedRecipe, params: dict) -> list[dict]:
    """The steps as plain dicts with every ``$param`` substituted."""
    out = []
    for i, step in enumerate(loaded.recipe.steps):
        raw = step.model_dump()
        res = {}
        for key, value in raw.items():
            res[key] = resolve_value(value, params, loaded.where(i, key), f"step '{step.id}': {key}")
        out.append(res)
    return out


def check_semantics(loaded: LoadedRecipe, params: dict | None = None) -> None:
    """Duplicate ids, unknown stations, references to missing/later steps or wrong kinds,
    points used that no measure step produces, undefined parameters."""
    rec = loaded.recipe
    params = parameter_values(loaded) if params is None else params
    steps = resolved_steps(loaded, params)
    seen: dict[str, int] = {}
    produced: dict[str, set] = {}
    for i, step in enumerate(steps):
        sid = step["id"]
        where = loaded.where(i, "id")
        if sid in seen:
            raise RecipeError(f"step '{sid}': id: duplicate id (first on line {loaded.step_line(seen[sid])})", context=where)
        if "station" in step and step["station"] not in rec.stations:
            raise RecipeError(
                f"step '{sid}': station: {step['station']!r} is not a station of this recipe"
                f" ({', '.join(rec.stations)})",
                context=loaded.where(i, "station"),
            )
        for key, kinds in STEP_REFS.get(step["kind"], {}).items():
            refs = step.get(key)
            if refs is None:
                continue
            for ref in refs if isinstance(refs, list) else [refs]:
                if ref == sid or (ref in [s["id"] for s in steps] and ref not in seen):
                    raise RecipeError(
                        f"step '{sid}': {key}: '{ref}' comes later in the recipe (a forward reference or cycle)",
                        context=loaded.where(i, key),
                    )
                if ref not in seen:
                    raise RecipeError(f"step '{sid}': {key}: no step '{ref}' before this one", context=loaded.where(i, key))
                ref_kind = steps[seen[ref]]["kind"]
                if ref_kind not in kinds:
                    raise RecipeError(
                        f"step '{sid}': {key}: '{ref}' is a {ref_kind} step; expected {' or '.join(kinds)}",
                        context=loaded.where(i, key),
                    )
        _check_points(loaded, i, step, produced)
        seen[sid] = i
        produced[sid] = _points_out(step, produced)


def _points_out(step: dict, produced: dict) -> set:
    kind = step["kind"]
    if kind == "measure":
        return set(step["points"])
    if kind == "transfer":
        return set(step["carry"])
    if kind == "average":
        return set(step["points"])
    return set()


def _check_points(loaded: LoadedRecipe, i: int, step: dict, produced: dict) -> None:
    sid = step["id"]

    def need(names, refs, key):
        have = set().union(*(produced.get(r, set()) for r in refs)) if refs else set()
        missing = [n for n in names if n not in have]
        if missing:
            raise RecipeError(
                f"step '{sid}': {key}: point(s) {', '.join(missing)} are not measured by {', '.join(refs)}",
                context=loaded.where(i, key),
            )

    kind = step["kind"]
    if kind == "frame":
        if len(step["direction_points"]) != 2:
            raise RecipeError(f"step '{sid}': direction_points: expected two points (TB1, TB2)", context=loaded.where(i, "direction_points"))
        need(step["direction_points"], step["measure"], "direction_points")
    elif kind == "locate":
        need(step["points"], [step["measure"]], "points")
        need(step["targets"], [step["measure"]], "targets")
    elif kind == "transfer":
        need(step["common"], [step["source"]], "common")
        tgt = produced.get(step["target"], set())
        missing = [n for n in step["common"] if n not in tgt]
        if missing:
            raise RecipeError(
                f"step '{sid}': common: point(s) {', '.join(missing)} are not measured by {step['target']}",
                context=loaded.where(i, "common"),
            )
        need(step["carry"], [step["source"]], "carry")
    elif kind == "average":
        need(step["points"], step["measure"], "points")
    elif kind == "consistency":
        need(step["reference"], [step["inside"]], "reference")
        need(step["check_points"], [step["inside"]], "check_points")
        need(step["check_points"], [step["outside"]], "check_points")
