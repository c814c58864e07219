"""pydantic models validated in plain Python when the data is plainly valid (start-up time).

campaign.yaml and the recipes are checked by pydantic models (fieldcal/campaign/manifest.py,
fieldcal/procedure/schema.py and the step kinds). Building a model's validator costs more
than a fresh ``fieldcal run`` validates with it (about 90 ms of CPU for the manifest, the 13
step kinds and the recipe), so the models are declared with ``defer_build`` and
:func:`validate` tries a plain check first, read from the models' own field declarations.

It accepts only what plainly conforms: values of exactly the declared type (an int where a
float is declared becomes that float, as pydantic makes it), the declared constraints met,
the model's ``after`` validators passed, no unknown key. Then it returns the instance
``model_construct`` makes of those values, which is the one pydantic's validation makes.
Anything else (a missing or unknown key, a number written as text, a bool where a number is
due, a declaration it does not know) returns None and the caller validates with pydantic,
whose error message (file, line, what was expected) is the contract, unchanged
(docs/startup-and-import.md). ``tests/test_plainvalid.py`` compares both on generated data.
"""

from __future__ import annotations

import re
import types
import typing
from typing import Any, Callable, Literal, Union

import annotated_types
from pydantic import BaseModel, BeforeValidator
from pydantic.fields import FieldInfo

_NO = object()  # "not plainly valid": the caller asks pydantic
_CONFIG = {"extra", "frozen", "defer_build", "title"}  # model_config keys whose meaning is known here
_checks: dict[type, Callable | None] = {}


def validate(model: type[BaseModel], data) -> BaseModel | None:
    """``model.model_validate(data)`` when ``data`` plainly conforms, else None (ask pydantic)."""
    check = _model_check(model)
    if check is None:
        return None
    out = check(data)
    return None if out is _NO else out


def dump(obj):
    """``obj.model_dump()`` for models of plain fields, without building a serializer:
    nested models as dicts, lists and dicts copied."""
    if isinstance(obj, BaseModel):
        return {k: dump(getattr(obj, k)) for k in type(obj).model_fields}
    if isinstance(obj, list):
        return [dump(v) for v in obj]
    if isinstance(obj, dict):
        return {k: dump(v) for k, v in obj.items()}
    return obj


def _model_check(model: type) -> Callable | None:
    if model not in _checks:
        if len(_checks) >= 512:  # models made on the fly (schema.recipe_model_of): bounded
            _checks.clear()
        _checks[model] = None  # a model that refers to itself is not plain
        _checks[model] = _build_model_check(model)
    return _checks[model]


def _build_model_check(model: type) -> Callable | None:
    dec = model.__pydantic_decorators__
    if (set(model.model_config) - _CONFIG or model.model_config.get("extra") != "forbid"
            or dec.validators or dec.field_validators or dec.root_validators or dec.field_serializers
            or dec.model_serializers or dec.computed_fields or model.__pydantic_root_model__
            or any(d.info.mode != "after" for d in dec.model_validators.values())):
        return None
    fields = {}
    for name, f in model.model_fields.items():
        if f.alias is not None or f.validation_alias is not None or f.exclude:
            return None
        check = _value_check(f.annotation, f.metadata)
        if check is None:
            return None
        fields[name] = (check, f.is_required())
    after = [d.func for d in dec.model_validators.values()]
    construct = model.model_construct

    def check(data):
        if type(data) is not dict:
            return _NO
        values = {}
        for k, v in data.items():
            spec = fields.get(k) if type(k) is str else None
            if spec is None:
                return _NO
            v = spec[0](v)
            if v is _NO:
                return _NO
            values[k] = v
        if any(req and k not in values for k, (_, req) in fields.items()):
            return _NO
        out = construct(**values)
        for f in after:
            try:
                if f(out) is not out:
                    return _NO
            except Exception:  # pydantic reports it (a ValueError is the model's own message)
                return _NO
        return out

    return check


def _value_check(tp, metadata=()) -> Callable | None:
    """A function value -> validated value (or _NO) for a declared type, None when not plain."""
    before, constraints = [], []
    for m in metadata:
        if isinstance(m, BeforeValidator):
            before.append(m.func)
        elif isinstance(m, (annotated_types.MinLen, annotated_types.MaxLen, annotated_types.Ge)):
            constraints.append(m)
        elif type(m).__name__ == "_PydanticGeneralMetadata" and set(vars(m)) == {"pattern"}:
            constraints.append(m)
        elif isinstance(m, FieldInfo) and m.discriminator is not None:
            return _tagged(tp, m.discriminator) if not (before or constraints) else None
        else:
            return None
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return _value_check(tp.__origin__, list(tp.__metadata__) + list(metadata))
    base = _type_check(tp, origin)
    if base is None:
        return None
    limits = [_constraint(c) for c in constraints]
    if None in limits:
        return None
    if not before and not limits:
        return base

    def check(v):
        for f in before:
            try:
                v = f(v)
            except Exception:
                return _NO
        v = base(v)
        # constraints on an Optional field are the inner type's: None passes them
        if v is _NO or (v is not None and not all(ok(v) for ok in limits)):
            return _NO
        return v

    return check


def _constraint(c) -> Callable | None:
    if isinstance(c, annotated_types.MinLen):
        return lambda v: len(v) >= c.min_length
    if isinstance(c, annotated_types.MaxLen):
        return lambda v: len(v) <= c.max_length
    if isinstance(c, annotated_types.Ge):
        return lambda v: v >= c.ge
    rx = re.compile(c.pattern)
    # Python's $ also matches before a final newline, pydantic's (Rust) does not: no newline at all
    return lambda v: "\n" not in v and rx.search(v) is not None


def _str(v):
    return v if type(v) is str else _NO


def _int(v):
    return v if type(v) is int else _NO


def _float(v):
    t = type(v)
    if t is float:
        return v
    return float(v) if t is int and -2**53 <= v <= 2**53 else _NO  # (exactly that float)


def _bool(v):
    return v if type(v) is bool else _NO


def _none(v):
    return v if v is None else _NO


def _any(v):
    return v


_SCALARS = {str: _str, int: _int, float: _float, bool: _bool, type(None): _none, Any: _any}


def _type_check(tp, origin) -> Callable | None:
    try:
        if tp in _SCALARS:
            return _SCALARS[tp]
    except TypeError:  # unhashable: not a plain type
        return None
    if origin is Literal:
        allowed = tp.__args__
        if not all(type(a) is str for a in allowed):
            return None
        return lambda v: v if type(v) is str and v in allowed else _NO
    if origin in (Union, types.UnionType):
        members = [_value_check(a) for a in tp.__args__]
        if None in members:
            return None

        def union(v):
            # each member takes only its own exact types, so at most one can: that one is
            # pydantic's choice; none, or more than one, is for pydantic to judge
            hits = [r for r in (m(v) for m in members) if r is not _NO]
            return hits[0] if len(hits) == 1 else _NO

        return union
    if origin is list:
        (item,) = tp.__args__
        item = _value_check(item)
        if item is None:
            return None

        def items(v):
            if type(v) is not list:
                return _NO
            out = [item(x) for x in v]
            return _NO if any(x is _NO for x in out) else out

        return items
    if origin is dict:
        key, value = tp.__args__
        value = _value_check(value)
        if key is not str or value is None:
            return None

        def mapping(v):
            if type(v) is not dict or not all(type(k) is str for k in v):
                return _NO
            out = {k: value(x) for k, x in v.items()}
            return _NO if any(x is _NO for x in out.values()) else out

        return mapping
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return lambda v: _model(tp, v)
    return None


def _model(tp, v):
    check = _model_check(tp)
    return _NO if check is None else check(v)


def _tagged(tp, key: str) -> Callable | None:
    """A discriminated union of models: the member whose ``Literal`` tag the data names."""
    if typing.get_origin(tp) not in (Union, types.UnionType):
        return None
    by_tag = {}
    for m in tp.__args__:
        f = m.model_fields.get(key) if isinstance(m, type) and issubclass(m, BaseModel) else None
        if f is None or typing.get_origin(f.annotation) is not Literal:
            return None
        for tag in f.annotation.__args__:
            by_tag[tag] = m

    def tagged(v):
        m = by_tag.get(v.get(key)) if type(v) is dict and type(v.get(key)) is str else None
        return _NO if m is None else _model(m, v)

    return tagged
