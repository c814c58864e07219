"""The seed methods' propagation stops, with its reason, above MAX_PROPAGATED_POINTS points per
station (docs/uncertainty.md, "Size"): no hang, no guessed uncertainty, auto refused."""

from __future__ import annotations

import pytest

from fieldcal.core import chains as ch
from fieldcal.core.instrument import find_model
from fieldcal.procedure import uncertainty as uq
from fieldcal.procedure.kinds import measure


class _Chain:
    def __init__(self, model):
        self._model = model
        self.ctx = type("Ctx", (), {"procedure": "p"})()

    def model(self, station):
        return self._model


def _rounds(n, k=3):
    return [{f"P{i}": [1000.0 + i, 2000.0 - i, 300.0 + 0.5 * i] for i in range(n)} for _ in range(k)]


def test_a_measure_step_at_the_limit_is_propagated_and_one_more_point_is_not():
    model = find_model("leica-at500")
    assert model is not None
    step = {"station": "S1", "id": "measure-s1"}
    n = uq.MAX_PROPAGATED_POINTS
    out = measure.linear(_Chain(model), step, {"rounds": _rounds(n)})
    assert len(out["rounds"]) == 3 and isinstance(next(iter(out["rounds"][0].values())), ch.Linear)
    with pytest.raises(uq.NotPropagated) as exc:
        measure.linear(_Chain(model), step, {"rounds": _rounds(n + 1)})
    msg = str(exc.value)
    assert f"station S1 measured {n + 1} points" in msg and f"at most {n} points per station" in msg
    assert "network-adjustment" in exc.value.hint
