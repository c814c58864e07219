"""Layouts: the paper's layouts, its simulation study (tables 2, 3) and the optimiser."""

from __future__ import annotations

import time

import numpy as np
import pytest

from fieldcal.core import layout as lay
from fieldcal.core import layout_optimize as lo
from fieldcal.errors import InputError

SD = 0.01


def edges(x):
    return sorted(np.linalg.norm(x[a] - x[b]) for a in range(4) for b in range(a))


def test_standard_layouts():
    tet = lay.regular_tetrahedron(5000).datum
    assert np.allclose(edges(tet), 5000)
    tri = lay.standard_layout("tri-rectangular").datum
    # paper table 1, layout 1 sized like layout 2: 5000, 4330.127, 4082.483
    assert np.allclose([tri[1, 0], tri[2, 1], tri[3, 2]], [5000, 4330.127, 4082.483], atol=1e-3)
    assert np.isclose((tri[1] @ tri[2]), 0) and np.isclose(tri[2] @ tri[3], 0)
    assert lay.general().datum[3, 1] == 5500.0
    with pytest.raises(InputError):
        lay.standard_layout("pyramid")


def test_study_reproduces_paper_sigma_m():
    rng = np.random.default_rng(1)
    studies, verdicts = lay.compare([lay.standard_layout("tri-rectangular"), lay.regular_tetrahedron(5000)],
                                    SD, mc_n=100_000, rng=rng)
    tri, tet = studies
    # paper sec. 4: sigma_m^2 = 13.611 and 16.375 sigma_d^2 by the sequential propagation
    assert tri.summaries["sequential"].variance_sum / SD**2 == pytest.approx(13.611, abs=5e-4)
    assert tet.summaries["sequential"].variance_sum / SD**2 == pytest.approx(16.375, abs=1e-9)
    assert tet.summaries["rigorous"].variance_sum / SD**2 == pytest.approx(28 / 3, rel=1e-9)
    assert abs(tet.summaries["monte_carlo"].variance_sum / tet.summaries["rigorous"].variance_sum - 1) < 0.02
    assert len(tri.experiments) == 3 and tri.experiments[0].mean.shape == (6,)
    win = {v.criterion.split(",")[0]: v for v in verdicts}
    assert win["sequential sigma_m^2"].winner == "tri-rectangular"       # the paper's conclusion
    assert win["rigorous sigma_m^2"].winner == "regular-tetrahedron"     # ... reversed rigorously
    assert win["rigorous sigma_m^2"].margin_pct == pytest.approx(100 * (1 - (28 / 3) / 13.6111), abs=0.05)
    assert win["monte_carlo sigma_m^2"].winner == "regular-tetrahedron"
    assert "wins" in win["rigorous sigma_m^2"].sentence()


def test_simulation_sigma_matches_rigorous_with_many_calibrations():
    s = lay.study(lay.general(), SD, experiments=1, calibrations=4000, mc_n=0,
                  rng=np.random.default_rng(8))
    ratio = s.experiments[0].sigma / s.unknown_sigma("rigorous")
    assert np.all(np.abs(ratio - 1) < 0.08)                 # 4000 samples: sd of ratio ~1.1 %
    assert s.experiments[0].rss < 10 * s.summaries["rigorous"].variance_sum / 4000


def test_paper_table2_tetrahedron_sigmas_side_with_rigorous():
    # Hu et al. 2014 table 2, layout 2, sigma of y3 and z4 (mm) in experiments 1-3
    y3 = np.array([0.0100, 0.0078, 0.0095])
    z4 = np.array([0.0087, 0.0082, 0.0074])
    s = lay.study(lay.regular_tetrahedron(5000), SD, experiments=1, calibrations=2, mc_n=0,
                  rng=np.random.default_rng(0))
    seq, rig = s.unknown_sigma("sequential"), s.unknown_sigma("rigorous")
    for obs, k in ((y3, 2), (z4, 5)):
        assert abs(np.log(obs.mean() / rig[k])) < abs(np.log(obs.mean() / seq[k]))


def test_larger_layout_study_uses_least_squares():
    x = np.vstack([lay.general().datum, [[4000, 4000, 6000]]])
    s = lay.study(lay.Layout("five", tuple(f"M{k + 1}" for k in range(5)), x), SD,
                  experiments=2, calibrations=20, mc_n=2000, rng=np.random.default_rng(3))
    assert "sequential" not in s.summaries and len(s.labels) == 9
    assert np.allclose(s.experiments[0].mean, s.designed, atol=0.05)


def test_optimize_inner_trace_finds_regular_tetrahedron():
    r = lo.optimize_layout("inner-trace", starts=3, rng=np.random.default_rng(0))
    tet = r.standard["regular-tetrahedron"]
    assert r.value <= tet * (1 + 1e-6)
    assert r.value == pytest.approx(3.75 * SD**2, rel=1e-4)    # the tetrahedron: 3.75 sigma_d^2
    assert np.ptp(edges(r.datum)) < 0.01 * np.mean(edges(r.datum))


def test_optimize_volume_beats_paper_layouts_and_is_fast():
    t0 = time.perf_counter()
    r = lo.optimize_layout("volume", volume=(1000, 1000, 1000, 4000, 4000, 4000), starts=4,
                           per_axis=4, rng=np.random.default_rng(0))
    assert time.perf_counter() - t0 < 30
    assert r.value <= min(r.standard.values())
    assert r.unit == "mm"
    x = r.coordinates
    assert np.all(x >= -1e-6) and np.all(x <= 5000 + 1e-6)
    d = [np.linalg.norm(x[a] - x[b]) for a in range(4) for b in range(a)]
    assert min(d) >= 500 - 1e-3


def test_optimize_variance_sum_respects_spacing():
    r = lo.optimize_layout("variance-sum", starts=2, min_spacing=1000, rng=np.random.default_rng(1))
    x = r.coordinates
    d = [np.linalg.norm(x[a] - x[b]) for a in range(4) for b in range(a)]
    assert min(d) >= 1000 - 1e-3
    assert r.value <= r.standard["regular-tetrahedron"]


def test_optimize_bad_input():
    with pytest.raises(InputError, match="volume"):
        lo.optimize_layout("volume", rng=np.random.default_rng(0))
    with pytest.raises(InputError, match="criterion"):
        lo.optimize_layout("pdop", rng=np.random.default_rng(0))


def test_degenerate_layouts_score_as_degenerate_not_crash():
    # coincident stations give NaN directions: the criterion is DEGENERATE, never LinAlgError
    x = np.zeros((4, 3))
    x[1, 0] = 1000.0
    x[2] = x[3] = [0.0, 1000.0, 0.0]
    nan = np.full((4, 3), np.nan)
    for name in lo.CRITERIA[:2]:
        assert lo.criterion_value(name, x, SD) == lo.DEGENERATE
        assert lo.criterion_value(name, nan, SD) == lo.DEGENERATE
    assert lo.inner_covariance(nan, SD) is None


@pytest.mark.parametrize("seed", [8, 14])
def test_optimize_variance_sum_skips_degenerate_starts(seed):
    # the README's example crashed with LinAlgError at these CLI seeds (default 8 starts)
    r = lo.optimize_layout("variance-sum", rng=np.random.default_rng(seed))
    assert np.isfinite(r.value) and r.value <= r.standard["regular-tetrahedron"]
    x = r.coordinates
    assert min(np.linalg.norm(x[a] - x[b]) for a in range(4) for b in range(a)) >= 500 - 1e-3
