"""The CLI's one-pass JSON writer is byte for byte what json.dumps(indent=1) made of the cleaned
value (fieldcal/cli/_output.py): every --json contract depends on it."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal.cli._output import _clean, dumps

leaves = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
                   st.text(), st.floats().map(np.float64), st.integers(-2**40, 2**40).map(np.int64))
values = st.recursive(
    leaves,
    lambda kids: st.one_of(st.lists(kids, max_size=6), st.lists(kids, max_size=4).map(tuple),
                           st.lists(st.floats(allow_nan=True), max_size=5),
                           st.dictionaries(st.one_of(st.text(max_size=4), st.integers(0, 3)), kids, max_size=5),
                           st.lists(st.floats(), max_size=6).map(np.array)),
    max_leaves=40)


def reference(obj) -> str:
    return json.dumps(_clean(obj), ensure_ascii=False, indent=1)


@settings(max_examples=400, deadline=None)
@given(values)
def test_same_bytes_as_the_standard_library(obj):
    assert dumps(obj) == reference(obj)


def test_keys_of_the_same_text_and_arrays():
    obj = {1: "int key", "1": "str key", "m": np.eye(2), "v": [0.1, -0.0, 1e300, float("nan")], "e": {}, "l": []}
    assert dumps(obj) == reference(obj)


def test_what_json_cannot_encode_still_raises():
    with pytest.raises(TypeError):
        dumps({"s": {1, 2}})
    with pytest.raises(TypeError):
        reference({"s": {1, 2}})
