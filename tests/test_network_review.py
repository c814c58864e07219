"""Review checks of the network adjustment against independent references (docs/network.md)."""

from dataclasses import replace

import numpy as np
import pytest

from fieldcal.core.network import Datum, Options, adjust
from fieldcal.errors import GeometryError
from fieldcal.sim.network import simulate_network


def _scaled_network():
    net, truth = simulate_network(4, 40, seed=9, distances=0, range_scale=True)
    net.shots.hvd[net.shots.station == 1, 2] *= 1 + 20e-6         # ST2 reads 20 ppm long
    nominal = {n: truth.points[j] for j, n in enumerate(net.point_names[:6])}
    return net, nominal


def test_nominal_coordinates_give_the_scale_when_every_station_has_a_range_scale():
    net, nominal = _scaled_network()
    # a free datum carries no scale: refused, saying what is missing
    with pytest.raises(GeometryError, match="scale is not determined"):
        adjust(net, Options(snoop=False))
    # fixed or weighted nominals do: every station's absolute range scale is estimated
    cov = {n: np.eye(3) * 1e-4 for n in nominal}
    for datum in (Datum("fixed", nominal=nominal), Datum("weighted", nominal=nominal, nominal_cov=cov)):
        res = adjust(replace(net, datum=datum), Options(snoop=False))
        sig = np.array([np.sqrt(res.stations_cov[i][-1, -1]) for i in range(4)])
        truth_scale = np.array([0.0, 20e-6, 0.0, 0.0])
        assert np.all(np.abs(res.state.scale - truth_scale) < 4 * sig), (res.state.scale, sig)
        assert sig.max() < 1e-6 and res.global_test["outcome"] == "pass"
