"""The registry of step kinds: one module per kind, one line per kind below.

Everything that depends on a kind (the recipe schema, the load checks, the engine, operator
decisions, campaign planning, the report's decision rule, the guide's result panel) asks this
registry; nothing else names kinds. The module contract is in docs/step-kinds.md.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import Callable, get_args

from fieldcal.procedure.kinds._base import StepModel, StepOutput  # noqa: F401  (re-exported)

# One line per kind, in the order of the recipe schema's union.
SHIPPED = (
    "fieldcal.procedure.kinds.station",
    "fieldcal.procedure.kinds.level",
    "fieldcal.procedure.kinds.measure",
    "fieldcal.procedure.kinds.check",
    "fieldcal.procedure.kinds.frame",
    "fieldcal.procedure.kinds.locate",
    "fieldcal.procedure.kinds.transfer",
    "fieldcal.procedure.kinds.average",
    "fieldcal.procedure.kinds.publish",
    "fieldcal.procedure.kinds.consistency",
    "fieldcal.procedure.kinds.distances",
    "fieldcal.procedure.kinds.selfcal",
    "fieldcal.procedure.kinds.adjust",
)


def _none(*_args):
    return None


def _empty(*_args):
    return ()


@dataclass(frozen=True)
class Kind:
    """A kind module read once, with the defaults of the optional parts filled in."""

    name: str
    model: type                                   # pydantic model of the step's keys
    run: Callable                                 # run(ctx, step) -> StepOutput
    refs: dict                                    # key -> kinds it may name (earlier steps)
    operator: bool                                # its data comes from the operator
    measurement: bool                             # a remeasure decision measures it again
    exclude: str | None                           # key of the fit points a decision may exclude
    points_out: Callable                          # points_out(step) -> points it produces
    check: Callable                               # check(step, checker): semantic load checks
    fields_read: Callable                         # fields_read(step) -> field names in its inputs
    fields_required: Callable                     # -> [(key, field)] an earlier procedure publishes
    fields_published: Callable                    # -> field names it publishes
    rule: Callable                                # rule(spec, result) -> (what, tol1, tol2, rule) | None
    panel: str | None                             # guide result panel: fits, consistency, points
    panel_title: Callable                         # panel_title(values) -> title of a points panel
    module: ModuleType

    def refs_of(self, step: dict) -> list[str]:
        """The ids of the earlier steps this step names, in key order."""
        out: list[str] = []
        for key in self.refs:
            v = step.get(key)
            if isinstance(v, str):
                out.append(v)
            elif isinstance(v, list):
                out.extend(v)
        return out

    @classmethod
    def of(cls, module: ModuleType) -> Kind:
        name = module.KIND
        model = module.Step
        tag = get_args(model.model_fields["kind"].annotation)
        if tag != (name,):
            raise TypeError(f"{module.__name__}: Step.kind must be Literal[{name!r}], not {tag}")
        return cls(
            name=name, model=model, run=module.run,
            refs=dict(getattr(module, "REFS", {})),
            operator=bool(getattr(module, "OPERATOR", False)),
            measurement=bool(getattr(module, "MEASUREMENT", False)),
            exclude=getattr(module, "EXCLUDE", None),
            points_out=getattr(module, "points_out", lambda step: set()),
            check=getattr(module, "check", _none),
            fields_read=getattr(module, "fields_read", _empty),
            fields_required=getattr(module, "fields_required", _empty),
            fields_published=getattr(module, "fields_published", _empty),
            rule=getattr(module, "rule", _none),
            panel=getattr(module, "PANEL", None),
            panel_title=getattr(module, "panel_title", lambda values: ""),
            module=module,
        )


# Shipped kinds are imported when first asked for by name (a kind module imports its own
# computations: a run of the seed methods needs neither the network adjustment nor the
# self-calibration, docs/startup-and-import.md); ``kinds()`` imports them all.
_BY_NAME = {path.rsplit(".", 1)[1]: path for path in SHIPPED}  # a shipped module is named as its kind
_KINDS: dict[str, Kind] = {}
_PLUGINS: dict[str, Kind] = {}
_version = [0]


def _shipped(name: str) -> Kind | None:
    k = _KINDS.get(name)
    if k is None and name in _BY_NAME:
        k = Kind.of(importlib.import_module(_BY_NAME[name]))
        if k.name != name:
            raise TypeError(f"{_BY_NAME[name]}: KIND must be {name!r}, not {k.name!r}")
        _KINDS[name] = k
    return k


def _load() -> dict[str, Kind]:
    """Every kind, shipped ones first in SHIPPED order."""
    table = {name: _shipped(name) for name in _BY_NAME}
    table.update(_PLUGINS)
    return table


def kinds() -> dict[str, Kind]:
    """Every registered kind by name, in registry order."""
    return _load()


def names() -> tuple[str, ...]:
    """The names of every registered kind, in registry order, without importing any."""
    return tuple(_BY_NAME) + tuple(_PLUGINS)


def kind(name: str) -> Kind:
    k = get(name)
    if k is None:
        raise KeyError(name)
    return k


def get(name: str) -> Kind | None:
    return _PLUGINS.get(name) or _shipped(name)


def version() -> int:
    """Changes whenever the registry does (the recipe schema is rebuilt from it)."""
    return _version[0]


def register(module: ModuleType) -> Kind:
    """Add a kind module that is not in SHIPPED (a plug-in, or a test's toy kind)."""
    k = Kind.of(module)
    old = get(k.name)
    if old is not None and old.module is not module:
        raise ValueError(f"a step kind {k.name!r} is already registered")
    if old is not None:  # the same module again (a shipped kind, or a plug-in): listed once
        return old
    _PLUGINS[k.name] = k
    _version[0] += 1
    return k


def unregister(name: str) -> None:
    """Remove a kind added with :func:`register` (shipped kinds stay)."""
    if name in _PLUGINS:
        del _PLUGINS[name]
        _version[0] += 1
