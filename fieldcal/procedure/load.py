"""Load, resolve and check recipes: schema first (pydantic), then semantics.

Every error names ``file:line: step 'id': key: what is wrong``.
"""

from __future__ import annotations

import hashlib
import math
import typing
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import ValidationError

from fieldcal import plainvalid, yamlfile
from fieldcal.errors import InputError, RecipeError
from fieldcal.procedure import kinds, yamlsrc
from fieldcal.procedure.risk import auto_false_fail, is_auto
from fieldcal.procedure.schema import recipe_model, recipe_model_of
from fieldcal.resources import data_dir


@dataclass(frozen=True)
class LoadedRecipe:
    recipe: object  # schema.recipe_model() instance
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

    def is_file(p: Path) -> bool:
        try:
            return p.is_file()
        except (OSError, ValueError):  # a name too long, a NUL byte: no such recipe
            return False

    cand = Path(name_or_path)
    if base_dir is not None and not cand.is_absolute():
        rel = base_dir / cand
        if is_file(rel):
            return rel
    if cand.suffix in (".yaml", ".yml") and is_file(cand):
        return cand
    shipped = data_dir("procedures") / f"{name_or_path}.yaml"
    if is_file(shipped):
        return shipped
    have = ", ".join(sorted(p.stem for p in data_dir("procedures").glob("*.yaml")))
    raise RecipeError(f"no recipe {name_or_path[:80]!r}",
                      hint=f"shipped recipes: {have}; or give a path to a .yaml file")


# Loaded recipes kept per process by (path, SHA-256 of the bytes, kinds registry version): a
# batch worker plans every campaign twice (its run and its report) from the same shipped
# recipes, and validating them is most of planning (docs/performance.md). A LoadedRecipe is
# never changed after loading; a changed file has other bytes and is loaded afresh.
_loaded: dict[tuple, LoadedRecipe] = {}
_LOADED_MAX = 64


def load_recipe(path) -> LoadedRecipe:
    path = Path(path)
    raw = yamlfile.read_bytes(path)
    key = (str(path), hashlib.sha256(raw).hexdigest(), kinds.version())
    hit = _loaded.get(key)
    if hit is not None:
        return hit
    loaded = _load_recipe(path, raw)
    if len(_loaded) >= _LOADED_MAX:
        _loaded.pop(next(iter(_loaded)))
    _loaded[key] = loaded
    return loaded


def _load_recipe(path: Path, raw: bytes) -> LoadedRecipe:
    data, lines, sha256 = yamlfile.load_bytes(raw, str(path))
    if not isinstance(data, dict):
        raise RecipeError("a recipe is a YAML mapping (name, version, title, stations, steps)", context=f"{path}:1")
    recipe = _plain_recipe(data)
    if recipe is None:  # not plainly valid: pydantic judges it, and names what is wrong
        try:
            recipe = recipe_model().model_validate(data)
        except ValidationError as exc:
            raise _step_error(exc, str(path), lines, data) from None
    loaded = LoadedRecipe(recipe, str(path), sha256, lines)
    check_semantics(loaded)
    return loaded


def _plain_recipe(data: dict):
    """The recipe when it plainly conforms to the schema of the kinds it names, else None."""
    steps = data.get("steps")
    if type(steps) is not list or not all(type(s) is dict and type(s.get("kind")) is str for s in steps):
        return None
    model = recipe_model_of({s["kind"] for s in steps})
    return None if model is None else plainvalid.validate(model, data)


def _step_error(exc: ValidationError, name: str, lines: dict, data: dict) -> RecipeError:
    loc = exc.errors()[0]["loc"]
    what = ""
    if len(loc) >= 2 and loc[0] == "steps" and isinstance(loc[1], int):
        steps = data.get("steps") or []
        sid = f"#{loc[1] + 1}"
        if loc[1] < len(steps) and isinstance(steps[loc[1]], dict):
            sid = steps[loc[1]].get("id", sid)
        what = f"step '{sid}': "
        # drop ('steps', i, <kind tag>) from the key shown
        err = exc.errors()[0]
        rest = list(err["loc"][2:])
        key_loc = rest[1:] if rest and rest[0] in kinds.names() else rest  # drop the union's kind tag only
        line = yamlsrc.line_of(lines, ("steps", loc[1]) + tuple(key_loc))
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        key = ".".join(str(x) for x in key_loc) or "kind"
        return RecipeError(f"{what}{key}: {msg}", context=f"{name}:{line}" if line else name)
    return yamlsrc.pydantic_error(exc, name, lines)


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
    """Defaults with the campaign's overrides, each checked against the parameter's type."""
    specs = loaded.recipe.parameters
    params = {}
    for k, p in specs.items():
        params[k] = check_parameter(k, p, p.default, yamlsrc_where(loaded, ("parameters", k)), "default")
    for k, v in (overrides or {}).items():
        if k not in params:
            raise RecipeError(
                f"parameters: {k!r} is not a parameter of {loaded.name}",
                context=where or loaded.path,
                hint=f"its parameters: {', '.join(sorted(params))}",
            )
        params[k] = check_parameter(k, specs[k], v, where or loaded.path, "parameters")
    return params


def yamlsrc_where(loaded: LoadedRecipe, loc) -> str:
    line = yamlsrc.line_of(loaded.lines, loc)
    return f"{loaded.path}:{line}" if line else loaded.path


_DOF = ("tx", "ty", "tz", "rx", "ry", "rz", "s")


def check_parameter(name: str, spec, value, where: str, what: str):
    """Validate one parameter value against ``spec.type``; returns the value (numbers as float)."""

    t = spec.type

    def bad(expected: str):
        return RecipeError(f"{what}: {name}: expected {expected}, got {value!r}", context=where)

    def number(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise bad("a number")
        return float(v)

    if t is None:
        return value
    if t == "points":
        if not isinstance(value, list) or not value or not all(isinstance(x, str) and x.strip() for x in value):
            raise bad("a list of point names such as [ERS1, ERS2]")

        dups = sorted(x for x, c in Counter(value).items() if c > 1)
        if dups:
            raise bad(f"distinct point names (repeated: {', '.join(dups)})")
        return list(value)
    if t == "choices":
        allowed = spec.choices or []
        if not isinstance(value, list) or not all(isinstance(x, str) and x in allowed for x in value):
            raise bad(f"a list drawn from {', '.join(allowed)}")
        return list(value)
    if t == "integer":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("a whole number")
        if spec.min is not None and value < spec.min:
            raise bad(f"a whole number >= {spec.min:g}")
        return value
    if t == "vector3":
        if not isinstance(value, list) or len(value) != 3:
            raise bad("three numbers [x, y, z] in mm")
        return [number(v) for v in value]
    if t == "length" and "tol" in name and isinstance(value, str):

        if not is_auto(value):
            raise bad("a tolerance > 0 mm, or auto (or auto 0.5%: the limit from the instrument model at that "
                      "false-fail probability)")
        try:
            auto_false_fail(value)
        except Exception as exc:
            raise bad(f"auto with a probability between 0 and 50 % ({exc})") from None
        return value.strip()
    v = number(value)
    if t == "length" and not v > 0:
        raise bad("a length > 0 mm")
    if spec.min is not None and v < spec.min:
        raise bad(f"a number >= {spec.min:g}")
    return v


def resolved_steps(loaded: LoadedRecipe, params: dict) -> list[dict]:
    """The steps as plain dicts with every ``$param`` substituted."""
    out = []
    for i, step in enumerate(loaded.recipe.steps):
        raw = plainvalid.dump(step)  # step.model_dump(), without building its serializer
        res = {}
        for key, value in raw.items():
            res[key] = resolve_value(value, params, loaded.where(i, key), f"step '{step.id}': {key}")
        out.append(res)
    return out


def _auto_keys(step: dict) -> tuple[str, ...]:
    """The keys of a step kind whose tolerance may be ``auto`` (the kind module's AUTO_KEYS)."""

    k = kinds.get(step.get("kind"))
    keys = tuple(getattr(k.module, "AUTO_KEYS", ())) if k is not None else ()
    return tuple(key for key in keys if is_auto(step.get(key)))


def check_resolved_types(loaded: LoadedRecipe, i: int, model, step: dict) -> None:
    """What the schema leaves open until parameters are substituted: a key typed "a number
    or a $parameter" (or "a list or a $parameter") must hold a number (a list) once
    resolved, so ``rounds: three`` fails here and not in the middle of a run."""

    for key, f in type(model).model_fields.items():
        args = typing.get_args(f.annotation)
        others = [a for a in args if a not in (str, type(None))]
        if str not in args or not others or any(typing.get_origin(a) is typing.Literal for a in others):
            continue
        v = step.get(key)
        if v is None:
            continue
        bad = None
        if isinstance(v, str) and key in _auto_keys(step):
            try:  # a tolerance that may be auto (docs/uncertainty.md): its probability in range
                auto_false_fail(v)
            except InputError as exc:
                raise RecipeError(f"step '{step['id']}': {key}: {exc.message}", context=loaded.where(i, key)) from None
            continue
        if isinstance(v, str):
            kinds = " or ".join("an integer" if a is int else "a number" if a is float else "a list"
                                for a in others)
            bad = f"expected {kinds} (or a $parameter), got {v!r}"
        elif int in others and float not in others:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not float(v).is_integer() or v < 1:
                bad = f"expected a whole number >= 1, got {v!r}"
        elif float in others:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                bad = f"expected a finite number, got {v!r}"
        if bad:
            raise RecipeError(f"step '{step['id']}': {key}: {bad}", context=loaded.where(i, key))


def check_semantics(loaded: LoadedRecipe, params: dict | None = None) -> None:
    """Duplicate ids, unknown stations, references to missing/later steps or wrong kinds,
    points used that no measure step produces, undefined parameters."""
    rec = loaded.recipe
    params = parameter_values(loaded) if params is None else params
    steps = resolved_steps(loaded, params)
    seen: dict[str, int] = {}
    all_ids = {s["id"] for s in steps}
    produced: dict[str, set] = {}
    for i, step in enumerate(steps):
        sid = step["id"]
        where = loaded.where(i, "id")
        check_resolved_types(loaded, i, rec.steps[i], step)
        if sid in seen:
            raise RecipeError(f"step '{sid}': id: duplicate id (first on line {loaded.step_line(seen[sid])})",
                              context=where)
        if "station" in step and step["station"] not in rec.stations:
            raise RecipeError(
                f"step '{sid}': station: {step['station']!r} is not a station of this recipe"
                f" ({', '.join(rec.stations)})",
                context=loaded.where(i, "station"),
            )
        kind = kinds.kind(step["kind"])
        for key, ref_kinds in kind.refs.items():
            refs = step.get(key)
            if refs is None:
                continue
            for ref in refs if isinstance(refs, list) else [refs]:
                if ref == sid or (ref in all_ids and ref not in seen):
                    raise RecipeError(
                        f"step '{sid}': {key}: '{ref}' comes later in the recipe (a forward reference or cycle)",
                        context=loaded.where(i, key),
                    )
                if ref not in seen:
                    raise RecipeError(f"step '{sid}': {key}: no step '{ref}' before this one",
                                      context=loaded.where(i, key))
                ref_kind = steps[seen[ref]]["kind"]
                if ref_kind not in ref_kinds:
                    raise RecipeError(
                        f"step '{sid}': {key}: '{ref}' is a {ref_kind} step; expected {' or '.join(ref_kinds)}",
                        context=loaded.where(i, key),
                    )
        kind.check(step, _Checker(loaded, i, step, produced, params))
        bad_dof = [d for d in step.get("dof") or () if d not in _DOF]
        if bad_dof:
            raise RecipeError(f"step '{sid}': dof: unknown degrees of freedom {', '.join(map(str, bad_dof))}"
                              f" (use {', '.join(_DOF)})", context=loaded.where(i, "dof"))
        seen[sid] = i
        produced[sid] = set(kind.points_out(step))
    for name, spec in rec.stations.items():
        if spec.level == "required" and not any(s["kind"] == "level" and s["station"] == name for s in steps):
            line = yamlsrc.line_of(loaded.lines, ("stations", name))
            raise RecipeError(f"stations: {name}: level is required but no level step measures it",
                              context=f"{loaded.path}:{line}" if line else loaded.path)


class _Checker:
    """What a kind's ``check(step, c)`` may use: ``need`` points of earlier steps, ``fail``, ``sees``."""

    def __init__(self, loaded: LoadedRecipe, i: int, step: dict, produced: dict, params: dict):
        self.loaded, self.i, self.step, self.produced, self.params = loaded, i, step, produced, params

    def fail(self, key: str, message: str):
        raise RecipeError(f"step '{self.step['id']}': {key}: {message}", context=self.loaded.where(self.i, key))

    def need(self, names, refs, key: str) -> None:
        """Every one of ``names`` is produced by one of the steps ``refs``."""
        have = set().union(*(self.produced.get(r, set()) for r in refs)) if refs else set()
        missing = [n for n in names if n not in have]
        if missing:
            self.fail(key, f"point(s) {', '.join(missing)} are not measured by {', '.join(refs)}")

    def sees(self, station: str) -> list:
        """The points the recipe says ``station`` sees (empty: not said)."""
        rec = self.loaded.recipe
        return resolve_value(rec.stations[station].sees, self.params, self.loaded.path, "sees")
