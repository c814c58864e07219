"""The recipe schema (pydantic): unknown keys are rejected, every step kind has its own keys.

Values that may come from a parameter are written ``$name`` (a list parameter inside a list
is spliced). Step references name an earlier step's ``id``. Lengths in mm.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field

Num = Union[float, str]          # a number or "$param"
Names = Union[list[str], str]     # a list of point names (items may be "$param") or "$param"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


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


class _Step(_Strict):
    id: str = Field(pattern=r"^[a-z0-9][a-z0-9-]*$")
    title: str
    instruction: str = ""


class StationStep(_Step):
    kind: Literal["station"]
    station: str


class LevelStep(_Step):
    kind: Literal["level"]
    station: str


class MeasureStep(_Step):
    kind: Literal["measure"]
    station: str
    points: Names
    rounds: Union[int, str] = "$rounds"


class CheckStep(_Step):
    kind: Literal["check"]
    measure: str
    tol: Num


class FrameStep(_Step):
    kind: Literal["frame"]
    level: str
    measure: list[str]
    direction_points: Names = "$direction_points"
    origin: Union[list[float], str] = "$origin"


class LocateStep(_Step):
    kind: Literal["locate"]
    measure: str
    field: str
    points: Names
    targets: Names = Field(default_factory=list)
    level: str | None = None
    dof: Names = Field(default_factory=lambda: ["tx", "ty", "tz", "rx", "ry", "rz"])
    rms_tol: Num
    max_tol: Num


class TransferStep(_Step):
    kind: Literal["transfer"]
    source: str
    target: str
    common: Names
    carry: Names
    dof: Names = Field(default_factory=lambda: ["tx", "ty", "tz", "rx", "ry", "rz"])
    rms_tol: Num
    max_tol: Num


class AverageStep(_Step):
    kind: Literal["average"]
    measure: list[str]
    transforms: str
    points: Names
    round_tol: Num


class PublishStep(_Step):
    kind: Literal["publish"]
    field: str
    source: str


class ConsistencyStep(_Step):
    kind: Literal["consistency"]
    outside: str
    inside: str
    reference: Names
    check_points: Names
    methods: Names = "$methods"
    dof: Names = Field(default_factory=lambda: ["tx", "ty", "tz", "rx", "ry", "rz"])
    mean_tol: Num
    all_tol: Num
    rms_tol: Num
    max_tol: Num


class DistancesStep(_Step):
    kind: Literal["distances"]
    station: str


class SelfCalStep(_Step):
    kind: Literal["selfcal"]
    distances: str
    stations: Names
    sigma_d: Num
    residual_tol: Num


Step = Annotated[
    Union[
        StationStep, LevelStep, MeasureStep, CheckStep, FrameStep, LocateStep, TransferStep,
        AverageStep, PublishStep, ConsistencyStep, DistancesStep, SelfCalStep,
    ],
    Field(discriminator="kind"),
]


class Recipe(_Strict):
    name: str = Field(pattern=r"^[a-z0-9][a-z0-9-]*$")
    version: int = Field(ge=1)
    title: str
    description: str = ""
    parameters: dict[str, Parameter] = Field(default_factory=dict)
    stations: dict[str, StationSpec]
    steps: list[Step] = Field(min_length=1)


# Which keys of each kind name other steps, and the kinds they may name.
STEP_REFS: dict[str, dict[str, tuple[str, ...]]] = {
    "check": {"measure": ("measure", "transfer")},
    "frame": {"level": ("level",), "measure": ("measure", "transfer")},
    "locate": {"measure": ("measure",), "level": ("level",)},
    "transfer": {"source": ("measure",), "target": ("measure",)},
    "average": {"measure": ("measure", "transfer"), "transforms": ("frame", "locate")},
    "publish": {"source": ("average", "selfcal")},
    "consistency": {"outside": ("average",), "inside": ("measure",)},
    "selfcal": {"distances": ("distances",)},
}


def json_schema() -> dict:
    """JSON Schema of a recipe file, for editors."""
    schema = Recipe.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "fieldcal procedure recipe"
    return schema
