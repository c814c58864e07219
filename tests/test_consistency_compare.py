"""The consistency comparison of all check points at once gives, bit for bit, what one point at a
time gave (fieldcal/procedure/kinds/consistency.py compare; the per-point loop is the oracle)."""

import json

import numpy as np
import pytest

from fieldcal.procedure.kinds.consistency import compare


def one_point_at_a_time(outside_rounds, inside_rounds, names, mean_tol, all_tol):
    out = {}
    for n in names:
        o = np.array([r[n] for r in outside_rounds], dtype=float)
        i = np.array([r[n] for r in inside_rounds], dtype=float)
        mean_diff = i.mean(axis=0) - o.mean(axis=0)
        both = np.vstack([o, i])
        max_diff = both.max(axis=0) - both.min(axis=0)
        mean_axes = ["pass" if abs(md) <= mean_tol else "fail" for md in mean_diff]
        max_axes = ["pass" if mx <= all_tol else "fail" for mx in max_diff]
        axes = ["pass" if a == b == "pass" else "fail" for a, b in zip(mean_axes, max_axes)]
        out[n] = {"mean_out": o.mean(axis=0).tolist(), "mean_in": i.mean(axis=0).tolist(),
                  "max_dev_out": np.abs(o - o.mean(axis=0)).max(axis=0).tolist(),
                  "max_dev_in": np.abs(i - i.mean(axis=0)).max(axis=0).tolist(),
                  "mean_diff": mean_diff.tolist(), "abs_mean_diff": np.abs(mean_diff).tolist(),
                  "max_diff": max_diff.tolist(), "outcome_axes": axes, "outcome_mean_axes": mean_axes,
                  "outcome_max_axes": max_axes, "outcome": "pass" if all(a == "pass" for a in axes) else "fail"}
    return out


@pytest.mark.parametrize("seed", range(40))
def test_same_bits_as_one_point_at_a_time(seed):
    rng = np.random.default_rng(seed)
    r_out, r_in, n = (int(v) for v in rng.integers(1, 12, size=3))
    names = [f"P{j}" for j in range(n)]
    scale = 10.0 ** int(rng.integers(-3, 5))

    def rounds(k):
        return [{p: (rng.normal(size=3) * scale + 1234.5678).tolist() for p in names} for _ in range(k)]

    outside, inside = rounds(r_out), rounds(r_in)
    if seed % 5 == 0:  # a point measured identically everywhere: zero spreads, exact ties
        for r in (*outside, *inside):
            r[names[0]] = [-0.0, 0.0, 1.0]
    args = (outside, inside, names, 0.01 * scale, 0.03 * scale)
    assert json.dumps(compare(*args)) == json.dumps(one_point_at_a_time(*args))


def test_no_points():
    assert compare([{}], [{}], [], 0.1, 0.1) == {}
