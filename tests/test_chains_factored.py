"""The factored form (docs/uncertainty.md, "Factored form") states the same first-order
covariances as the dense sensitivities it replaced (fieldcal.core.chains.dense_reference):
per point, between points of one field and of different fields, after a field is stored and
read back, on random geometries (hypothesis); and a campaign states the same uncertainty,
risks and outcomes either way."""

from __future__ import annotations

import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldcal.app.campaigns import run
from fieldcal.core import chains as ch
from fieldcal.core.instrument import SHIPPED_MODELS
from fieldcal.core.transforms import rotation_about
from tests.campaign_helpers import make_campaign, seed_site

MODEL = SHIPPED_MODELS["leica-at500"]
RTOL = 1e-10


def assert_same_joint(qs, refs, what=""):
    """The joint covariance of ``qs`` equals that of ``refs`` to RTOL of sqrt(C_ii C_jj)."""
    C, R = ch.stack(qs).cov(), ch.stack(refs).cov()
    d = np.sqrt(np.outer(np.diag(R), np.diag(R))) + 1e-300
    assert (np.abs(C - R) / d).max() < RTOL, what
    for q, r, c in zip(qs, refs, ch.covariances(qs)):  # the per-point path
        dd = np.sqrt(np.outer(np.diag(r.cov()), np.diag(r.cov()))) + 1e-300
        assert (np.abs(c - r.cov()) / dd).max() < RTOL, what
        assert np.allclose(q.value, r.value, rtol=0, atol=1e-9)


def site(rng, n_fit, n_tg, rounds):
    """Two stations measuring fit points and targets, TB1/TB2, in several rounds (station frames, mm)."""
    names = [f"F{i}" for i in range(n_fit)]
    targets = [f"T{j}" for j in range(n_tg)]
    world = {n: rng.uniform([-4000, -4000, -500], [4000, 4000, 2500]) for n in names + targets}
    world["TB1"], world["TB2"] = np.array([-3000.0, 200.0, 100.0]), np.array([3500.0, -300.0, 150.0])
    out = {}
    for st_name in ("A", "B"):
        R = rotation_about([0.0, 0.0, 1.0], rng.uniform(0, 6)) @ rotation_about(rng.normal(size=3), 1e-3)
        t = rng.uniform(-2000, 2000, 3)
        local = {n: R.T @ (p - t) for n, p in world.items()}
        vals = [{n: (p + rng.normal(size=3) * 0.01).tolist() for n, p in local.items()} for _ in range(rounds)]
        out[st_name] = (vals, R.T @ np.array([0.0, 0.0, 1.0]))
    return names, targets, out


def chain(names, targets, data, free, via_store):
    """External field at A (level frame), method 1 at B (a fit on it), method 3 (A located in B),
    a fitted direction, and, with ``via_store``, the method-1 field stored and read back."""
    vals_a, up_a = data["A"]
    vals_b, up_b = data["B"]
    everything = names + targets + ["TB1", "TB2"]
    ra = ch.measured_rounds(MODEL, vals_a, everything, "A")
    rb = ch.measured_rounds(MODEL, vals_b, everything, "B")
    lva, lvb = ch.level(MODEL, up_a, "A/level"), ch.level(MODEL, up_b, "B/level")
    ext = ch.level_frame_field(lva, ra, "TB1", "TB2", names + targets, [3000.0, 0.0, 5000.0])
    inner, poses = ch.fitted_field(rb, ext, names, targets, free=free)
    if via_store:
        stored = json.loads(json.dumps(ch.field_to_json(inner)))
        inner = ch.field_from_json({n: q.value.tolist() for n, q in inner.items()}, stored)
    two = ch.two_station_field(lvb, ra, rb, names, "TB1", "TB2", targets, [0.0, 0.0, 0.0], free=free)
    # a later fit on the (read back) field: a consistency station located on it
    again, _ = ch.fitted_field(ra, {**ext, **inner}, targets if len(targets) >= 3 else names,
                               names[:2], free=free)
    direction = ch.fitted_direction([rb[0][n] for n in names], [ext[n] for n in names], lvb, names, free=free)
    diffs = [ch.difference(inner[t], two[t]) for t in targets]
    return ([ext[n] for n in names + targets] + [inner[t] for t in targets] + [two[t] for t in targets]
            + list(again.values()) + [direction] + diffs + [p for p in poses])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(3, 9), st.integers(0, 5), st.integers(1, 3), st.booleans(),
       st.booleans())
def test_factored_chains_equal_the_dense_ones(seed, n_fit, n_tg, rounds, similarity, via_store):
    free = ("tx", "ty", "tz", "rx", "ry", "rz", "s") if similarity else ("tx", "ty", "tz", "rx", "ry", "rz")
    names, targets, data = site(np.random.default_rng(seed), n_fit, n_tg, rounds)
    got = chain(names, targets, data, free, via_store)
    assert any(q.factored for q in got)
    with ch.dense_reference():
        ref = chain(names, targets, data, free, False)
    assert not any(q.factored for q in ref)
    assert_same_joint(got, ref)
    m, t = len(names) + len(targets), len(targets)
    for lo, hi in [(0, m), (m, m + t), (m + t, m + 2 * t)]:  # one field's points: array-wise together
        for c, r in zip(ch.covariances(got[lo:hi]), ref[lo:hi]):
            d = np.sqrt(np.outer(np.diag(r.cov()), np.diag(r.cov()))) + 1e-300
            assert (np.abs(c - r.cov()) / d).max() < RTOL
    # cross-covariances through the factored pairs, the other way round too
    for a, b in [(got[0], got[-1]), (got[len(names)], got[-2]), (got[-3], got[1])]:
        ia, ib = got.index(a), got.index(b)
        assert np.allclose(ch.cross_cov(a, b), ch.cross_cov(ref[ia], ref[ib]), rtol=1e-9, atol=1e-18)


def test_a_field_of_many_points_stays_linear_in_size():
    # 400 points fitted on 400: each point keeps a few own columns and the shared pose, never
    # the 3 x 400 x rounds columns of every other point
    rng = np.random.default_rng(1)
    names, targets, data = site(rng, 400, 400, 2)
    vals_b, _ = data["B"]
    rb = ch.measured_rounds(MODEL, vals_b, names + targets, "B")
    nominal = {n: ch.exact(np.asarray(vals_b[0][n]) + 100.0) for n in names}
    field, _ = ch.fitted_field(rb, nominal, names, targets)
    q = field[targets[0]]
    assert q.factored and q.local().matrix().shape[1] == 3 * 2  # its own two shots
    stored = ch.field_to_json(field)
    assert len(stored["nodes"]) == 2  # one pose per round, stored once
    assert sum(len(v["keys"]) for v in stored["sensitivities"].values()) == 2 * len(targets)


def _run(tmp, name, dense):
    folder = make_campaign(tmp, seed_site(auto=True, seed=11), name=name)
    if dense:
        with ch.dense_reference():
            return run(folder)
    return run(folder)


def test_the_demo_states_the_same_with_and_without_the_factored_form(tmp_path):
    got, ref = _run(tmp_path, "f", False), _run(tmp_path, "d", True)
    assert got.outcome == ref.outcome and set(got.uncertainty) == set(ref.uncertainty) == set(got.fields)
    for field, pts in ref.uncertainty.items():
        for p, v in pts.items():
            c, r = np.array(got.uncertainty[field][p]["cov"]), np.array(v["cov"])
            assert (np.abs(c - r) / np.sqrt(np.outer(np.diag(r), np.diag(r)))).max() < RTOL, (field, p)
    assert [s.outcome for s in got.steps] == [s.outcome for s in ref.steps]
    assert {k: v.get("false_fail") for k, v in got.risk["tolerances"].items()} == \
        {k: v.get("false_fail") for k, v in ref.risk["tolerances"].items()}


def test_a_published_field_keeps_its_first_order_form_under_a_key_of_its_own(tmp_path):
    # an older fieldcal reads only a top-level "sensitivities" (nested lists of numbers): under
    # "first_order" the base64 form is not there for it to misread (it says the field states
    # no uncertainty instead of failing with exit 3); this version reads the field back
    from fieldcal.procedure import uncertainty as uq
    from fieldcal.store import Store

    folder = make_campaign(tmp_path, seed_site(seed=6), name="c")
    result = run(folder)
    assert result.fields
    with Store.open(folder / "fieldcal.db") as store:
        for name, pts in store.fields().items():
            unc = store.field_provenance(name)["uncertainty"]
            assert unc["stated"] and "sensitivities" not in unc and "via" not in unc
            back = ch.field_from_json(pts, json.loads(json.dumps(unc["first_order"])))
            for p, q in back.items():
                assert np.allclose(q.cov(), unc["points"][p]["cov"], rtol=1e-12, atol=1e-18)
            assert set(uq.FIRST_ORDER_KEYS) >= {"first_order", "sensitivities"}
