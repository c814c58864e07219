"""Every published point states its uncertainty at any number of points (the factored form,
docs/uncertainty.md); the joint statistics (the risk of a tolerance, the method agreement's
joint test) stop, with their reason, above MAX_JOINT_POINTS points: no hang, no guessed
risk, auto refused."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from fieldcal.app.campaigns import run
from fieldcal.core import chains as ch
from fieldcal.core.instrument import find_model
from fieldcal.errors import InputError
from fieldcal.procedure import uncertainty as uq
from fieldcal.procedure.kinds import measure
from fieldcal.sim.site import simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from bigsite import big_site  # noqa: E402  (bench/ is not a package)


class _Chain:
    def __init__(self, model):
        self._model = model
        self.ctx = type("Ctx", (), {"procedure": "p"})()

    def model(self, station):
        return self._model


def _rounds(n, k=3):
    return [{f"P{i}": [1000.0 + i, 2000.0 - i, 300.0 + 0.5 * i] for i in range(n)} for _ in range(k)]


def test_a_measure_step_is_propagated_at_any_size_and_a_joint_statistic_up_to_the_limit():
    model = find_model("leica-at500")
    assert model is not None
    step = {"station": "S1", "id": "measure-s1"}
    n = uq.MAX_JOINT_POINTS
    out = measure.linear(_Chain(model), step, {"rounds": _rounds(10 * n)})
    assert len(out["rounds"]) == 3 and len(out["rounds"][0]) == 10 * n
    assert isinstance(next(iter(out["rounds"][0].values())), ch.Linear)
    uq.joint_size(range(n), "the risk of a round tolerance")
    with pytest.raises(uq.NotPropagated) as exc:
        uq.joint_size(range(n + 1), "the risk of a round tolerance")
    msg = str(exc.value)
    assert f"its {n + 1} points" in msg and f"at most {n}" in msg and "the risk of a round tolerance" in msg
    assert "network-adjustment" in exc.value.hint


def test_a_campaign_over_the_limit_states_every_point_and_says_why_a_risk_is_not(tmp_path):
    site = big_site(100, rounds=3, seed=3)  # stations of about 100 points, fields of 70
    report = run(simulate(site, tmp_path / "big"))
    assert set(report.uncertainty) == set(report.fields) == {
        "external", "inner/multipoint", "inner/two-point-level", "inner/two-station"}
    for field, pts in report.fields.items():
        assert set(report.uncertainty[field]) == set(pts) and len(pts) > uq.MAX_JOINT_POINTS
        for p in pts:
            c = np.array(report.uncertainty[field][p]["cov"])
            assert np.all(np.linalg.eigvalsh(c) > 0)
    assert report.risk["not_stated"]  # the tolerances' risks, each step saying why
    said = [s.message for s in report.steps if "risk not stated" in s.message]
    assert said and all(f"stated for at most {uq.MAX_JOINT_POINTS}" in m for m in said)
    publish = [s.message for s in report.steps if s.kind == "publish"]
    assert publish and all("largest standard uncertainty" in m for m in publish)


def test_auto_over_the_limit_is_refused_with_the_hint(tmp_path):
    site = big_site(100, rounds=3, seed=3)
    procs = [p.model_copy(update={"parameters": {**p.parameters, "round_tol_mm": "auto"}})
             if "round_tol_mm" in p.parameters else p for p in site.procedures]
    folder = simulate(site.model_copy(update={"procedures": procs}), tmp_path / "auto")
    with pytest.raises(InputError) as exc:
        run(folder)
    assert "round_tol: auto" in str(exc.value) and f"at most {uq.MAX_JOINT_POINTS}" in str(exc.value)
