"""Network adjustment core (docs/network.md): simulated networks with a known truth (seeded)."""

import numpy as np
import pytest

from fieldcal.core.bestfit import fit
from fieldcal.core.network import LEVEL_OBSERVED, Datum, Options, StationSpec, adjust
from fieldcal.errors import FieldcalError, GeometryError, InputError
from fieldcal.sim.network import simulate_network


def _mahalanobis(res, truth, names):
    """Squared Mahalanobis distances of the points from the truth moved into the result's datum."""
    K = [names.index(n) for n in res.datum_points]
    up = None if all(s.kind == "6dof" for s in res.network.stations) else [0.0, 0.0, 1.0]
    T = fit([names[k] for k in K], truth.points[K], res.points_xyz[K], up=up).transform \
        if res.datum_kind == "free" else None
    tp = T.apply(truth.points) if T is not None else truth.points
    e = res.points_xyz - tp
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(res.points_cov), e)


def test_adjusted_points_lie_within_their_stated_uncertainty():
    m2 = []
    for seed in range(40):
        net, truth = simulate_network(5, 50, seed=seed)
        res = adjust(net, Options(snoop=False))
        assert res.converged and res.rows["redundancy"].sum() == pytest.approx(res.dof, rel=1e-9)
        m2.append(_mahalanobis(res, truth, net.point_names))
    mean = float(np.mean(np.concatenate(m2)))
    assert 2.7 <= mean <= 3.3, mean


def test_a_free_datum_over_a_few_points_has_a_consistent_covariance():
    m2 = []
    for seed in range(20):
        net, truth = simulate_network(5, 40, seed=200 + seed, kind="6dof")
        res = adjust(_copy_datum(net, Datum("free", ["P0001", "P0007", "P0013", "P0020", "P0031"])),
                     Options(snoop=False))
        m2.append(_mahalanobis(res, truth, net.point_names))
    assert 2.6 <= float(np.mean(np.concatenate(m2))) <= 3.4


@pytest.mark.parametrize("kind", ["6dof", "level-observed"])
def test_other_station_kinds_are_consistent_too(kind):
    m2 = []
    for seed in range(15):
        net, truth = simulate_network(5, 40, seed=100 + seed, kind=kind, sigma_level_rad=2e-6)
        res = adjust(net, Options(snoop=False))
        m2.append(_mahalanobis(res, truth, net.point_names))
    assert 2.6 <= float(np.mean(np.concatenate(m2))) <= 3.4


def _copy_datum(net, datum):
    from dataclasses import replace

    return replace(net, datum=datum)


def test_datum_invariant_results_are_identical_across_datums():
    net, truth = simulate_network(6, 60, per_point=4, seed=7, kind="6dof", distances=5)
    sols = [adjust(_copy_datum(net, d), Options(snoop=False)) for d in (
        Datum("free", None), Datum("free", ["P0001", "P0005", "P0010", "P0033"]), Datum("station", station="ST3"))]
    ref = sols[0]
    d_ref = np.linalg.norm(ref.points_xyz[:, None] - ref.points_xyz[None], axis=2)
    for s in sols[1:]:
        assert s.sigma0 == pytest.approx(ref.sigma0, rel=1e-9)
        assert np.allclose(s.rows["residual"], ref.rows["residual"], atol=1e-9)
        d = np.linalg.norm(s.points_xyz[:, None] - s.points_xyz[None], axis=2)
        assert np.abs(d - d_ref).max() < 1e-7
        assert np.allclose(s.rows["redundancy"], ref.rows["redundancy"], atol=1e-9)
    # the free datum over all points has the minimum trace of all point covariances
    assert np.trace(ref.points_cov.sum(0)) < np.trace(sols[2].points_cov.sum(0))


def test_tight_level_pseudo_observation_equals_the_levelled_solution():
    net, _ = simulate_network(5, 50, seed=11)
    lev = adjust(net, Options(snoop=False))
    from dataclasses import replace

    specs = [StationSpec(s.name, LEVEL_OBSERVED, np.array([0.0, 0.0, 1.0]), 1e-11) for s in net.stations]
    obs = adjust(replace(net, stations=specs), Options(snoop=False))
    assert obs.dof == lev.dof
    assert obs.sigma0 == pytest.approx(lev.sigma0, rel=1e-6)
    assert np.abs(obs.points_xyz - lev.points_xyz).max() < 1e-6
    assert np.abs(obs.points_cov - lev.points_cov).max() < 1e-9


def test_weighted_datum_with_loose_nominals_behaves_like_a_free_network():
    net, truth = simulate_network(5, 40, seed=5)
    nominal = {n: truth.points[j] for j, n in enumerate(net.point_names[:6])}
    res = adjust(_copy_datum(net, Datum("weighted", nominal=nominal,
                                        nominal_cov={n: np.eye(3) * 0.02 ** 2 for n in nominal})), Options(snoop=False))
    e = res.points_xyz - truth.points
    m2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(res.points_cov), e)
    assert np.mean(m2) < 6.0 and res.global_test["outcome"] == "pass"


def test_fixed_datum_holds_the_nominals():
    net, truth = simulate_network(5, 40, seed=6)
    nominal = {n: truth.points[j] for j, n in enumerate(net.point_names[:5])}
    res = adjust(_copy_datum(net, Datum("fixed", nominal=nominal)), Options(snoop=False))
    assert np.abs(res.points_xyz[:5] - truth.points[:5]).max() == 0.0
    assert np.abs(res.points_cov[:5]).max() == 0.0
    assert np.abs(res.points_xyz - truth.points).max() < 0.1


def test_range_scale_is_estimated_with_a_scale_bar():
    net, truth = simulate_network(4, 40, seed=9, distances=4, range_scale=True)
    d = net.shots.hvd[:, 2]
    net.shots.hvd[net.shots.station == 1, 2] *= 1 + 20e-6         # station ST2 reads 20 ppm long
    res = adjust(net, Options(snoop=False))
    scales = res.state.scale
    sig = np.sqrt(res.stations_cov[1][-1, -1])
    assert abs(scales[1] - scales[0] - 20e-6) < 5 * sig + 1e-7
    assert d is not None


def test_sidak_snooping_finds_injected_blunders_and_nothing_else():
    net, _ = simulate_network(50, 2000, per_point=8, seed=21, kind="6dof")
    rng = np.random.default_rng(5)
    shots = rng.choice(len(net.shots), 5, replace=False)
    kinds = [0, 1, 2, 2, 0]
    for s, k in zip(shots, kinds):
        sigma = np.sqrt(net.shots.cov[s, k, k])
        net.shots.hvd[s, k] += 8 * sigma * rng.choice([-1, 1])
    res = adjust(net, Options(alpha=0.05))
    found = sorted(r["index"] for r in res.removed)
    assert found == sorted(shots.tolist())
    assert [r["kind"] for r in sorted(res.removed, key=lambda r: r["index"])] == \
        [("hz", "v", "d")[k] for _, k in sorted(zip(shots, kinds))]
    assert not res.flagged().any() and res.global_test["outcome"] == "pass"


def test_a_station_with_two_common_points_is_refused_in_one_line():
    net, _ = simulate_network(3, 30, seed=2)
    keep = (net.shots.station != 2) | np.isin(net.shots.point, [0, 1]) | (net.shots.point >= 25)
    # ST3 sees P0001, P0002 with the others and its own P0026..P0030 that nobody else sees
    keep &= ~((net.shots.station != 2) & (net.shots.point >= 25))
    from dataclasses import replace

    sh = net.shots
    shots = replace(sh, station=sh.station[keep], point=sh.point[keep], hvd=sh.hvd[keep], cov=sh.cov[keep],
                    xyz=sh.xyz[keep], where=[w for w, k in zip(sh.where, keep) if k])
    with pytest.raises(GeometryError) as e:
        adjust(replace(net, shots=shots))
    assert "station ST3 shares only 2 point(s) (P0001, P0002)" in str(e.value) and "\n" not in str(e.value)


def test_unknown_datum_point_and_non_converging_start_are_one_line_errors():
    net, _ = simulate_network(3, 20, seed=4)
    with pytest.raises(InputError, match="unknown datum point 'P99'"):
        adjust(_copy_datum(net, Datum("free", ["P0001", "P0002", "P99"])))
    with pytest.raises(GeometryError, match="did not converge in 1 iterations"):
        adjust(net, Options(max_iterations=1))
    with pytest.raises(FieldcalError, match="unknown datum station"):
        adjust(_copy_datum(net, Datum("station", station="ST9")))


def test_variance_components_recover_a_too_optimistic_angle_model():
    net, truth = simulate_network(6, 120, seed=13)
    rng = np.random.default_rng(1)
    extra = np.sqrt(net.shots.cov[:, 0, 0]) * np.sqrt(3.0)       # Hz noise is really 2x the stated sigma
    net.shots.hvd[:, 0] += rng.standard_normal(len(extra)) * extra
    plain = adjust(net, Options(snoop=False))
    assert plain.global_test["outcome"] == "fail"
    res = adjust(net, Options(snoop=False, variance_components=True))
    f = res.variance_factors
    assert f["leica-at500:hz"] == pytest.approx(2.0, rel=0.1)
    assert f["leica-at500:v"] == pytest.approx(1.0, rel=0.1) and f["leica-at500:d"] == pytest.approx(1.0, rel=0.15)
    assert res.global_test["outcome"] == "pass"


def test_collinear_free_datum_points_are_refused():
    net, truth = simulate_network(4, 30, seed=3, kind="6dof")
    line = [0, 1, 2]
    for k, j in enumerate(line):
        truth_p = truth.points[0] + k * np.array([1000.0, 500.0, 100.0])
        sel = net.shots.point == j
        u = np.einsum("nji,nj->ni", truth.R[net.shots.station[sel]], truth_p - truth.c[net.shots.station[sel]])
        from fieldcal.core.network.model import to_hvd

        net.shots.hvd[sel] = to_hvd(u)
        net.shots.xyz[sel] = u
    with pytest.raises(GeometryError, match="collinear"):
        adjust(_copy_datum(net, Datum("free", ["P0001", "P0002", "P0003"])), Options(snoop=False))
