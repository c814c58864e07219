"""The recipe schema (pydantic): unknown keys are rejected, every step kind has its own keys.

Values that may come from a parameter are written ``$name`` (a list parameter inside a list
is spliced). Step references name an earlier step's ``id``. Lengths in mm. The steps' models
come from the step kind registry (fieldcal/procedure/kinds, docs/step-kinds.md).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import Field

from fieldcal.procedure import kinds
from fieldcal.procedure.kinds._base import Names
from fieldcal.procedure.kinds._base import Strict as _Strict

ParamType = Literal["points", "number", "length", "integer", "vector3", "choices"]


class Parameter(_Strict):
    """A recipe parameter. ``type`` is checked for the default and for every override:
    points (a list of point names), number, length (mm, > 0), integer (>= min), vector3
    (three numbers, mm), choices (a list drawn from ``choices``)."""

    default: Any
    type: ParamType | None = None
    description: str = ""
    unit: str | None = None
    min: float | None = None
    choices: list[str] | None = None


class StationSpec(_Strict):
    title: str
    instruction: str
    sees: Names = Field(default_factory=list)
    level: Literal["required", "optional", "none"] = "none"


def _recipe_model(steps_union) -> type:
    class Recipe(_Strict):
        name: str = Field(pattern=r"^[a-z0-9][a-z0-9-]*$")
        version: int = Field(ge=1)
        title: str
        description: str = ""
        parameters: dict[str, Parameter] = Field(default_factory=dict)
        stations: dict[str, StationSpec]
        steps: list[steps_union] = Field(min_length=1)

    return Recipe


_built: dict[int, type] = {}


def recipe_model() -> type:
    """The Recipe model for the kinds registered now (rebuilt when the registry changes)."""
    v = kinds.version()
    if v not in _built:
        models = tuple(k.model for k in kinds.kinds().values())
        union = Annotated[Union[models], Field(discriminator="kind")] if len(models) > 1 else models[0]
        _built.clear()
        _built[v] = _recipe_model(union)
    return _built[v]


_of_kinds: dict[tuple, type] = {}


def recipe_model_of(names) -> type | None:
    """A Recipe model like recipe_model() whose steps are of the named kinds only (None when
    one is not registered): for the plain check of a recipe (fieldcal.plainvalid), which so
    imports only the kind modules the recipe uses (docs/startup-and-import.md). A recipe it
    accepts holds the values recipe_model() gives it; recipe_model() judges every other."""
    order = kinds.names()
    if not set(names) <= set(order):
        return None
    key = (kinds.version(),) + tuple(n for n in order if n in set(names))
    if key not in _of_kinds:
        models = tuple(kinds.kind(n).model for n in key[1:])
        if not models:
            return None
        union = Annotated[Union[models], Field(discriminator="kind")] if len(models) > 1 else models[0]
        if len(_of_kinds) >= 64:
            _of_kinds.clear()
        _of_kinds[key] = _recipe_model(union)
    return _of_kinds[key]


def __getattr__(name: str):
    if name == "Recipe":  # the model of the registered kinds, as a module attribute
        return recipe_model()
    raise AttributeError(name)


def json_schema() -> dict:
    """JSON Schema of a recipe file, for editors."""
    schema = recipe_model().model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "fieldcal procedure recipe"
    return schema
