"""Helmert 7-parameter cases typed in from ../shared/oracles/helmert.json (sources inline).

Units there: m, arc-seconds, ppm; the core takes rad and a dimensionless scale.
"""

import numpy as np
import pytest

from fieldcal.core.helmert import ARCSEC, Helmert, estimate, rotation_matrix
from fieldcal.errors import GeometryError, InputError

CASES = [
    # IOGP GN 7-2 / EPSG 1033 & 9606 (published to cm)
    ("pv", False, [0, 0, 4.5], [0, 0, 0.554], 0.219, [3657660.66, 255768.55, 5201382.11],
     [3657660.78, 255778.43, 5201387.75], 0.01),
    # IOGP GN 7-2 / EPSG 1032 & 9607 (same point, rotation sign flipped)
    ("cf", False, [0, 0, 4.5], [0, 0, -0.554], 0.219, [3657660.66, 255768.55, 5201382.11],
     [3657660.78, 255778.43, 5201387.75], 0.01),
    # PROJ more_builtins.gie (Jivall, ITRF2008 -> ETRS89)
    ("cf", False, [0.67678, 0.65495, -0.52827], [-0.022742, 0.012667, 0.022704], -0.0107,
     [3565285.0, 855949.0, 5201383.0], [3565285.41342351, 855948.67986759, 5201382.72939791], 1e-6),
    # PROJ more_builtins.gie (KMStrans2 ED50 -> ETRS89, exact rotation matrix)
    ("cf", True, [-81.0703, -89.3603, -115.7526], [-0.48488, -0.02436, -0.41321], -0.540645,
     [3494994.3012, 1056601.9725, 5212382.1666], [3494909.84026368, 1056506.78938633, 5212265.66699761], 1e-6),
    # ICSM GDA2020 Technical Manual (Alice Springs), PROJ GDA.gie
    ("cf", False, [0.06155, -0.01087, -0.04019], [-0.0394924, -0.0327221, -0.0328979], -0.009994,
     [-4052051.7643, 4212836.2017, -2545106.0245], [-4052052.7379, 4212835.9897, -2545104.5898], 7.5e-5),
]


@pytest.mark.parametrize("conv,exact,t,r,s,inp,out,tol", CASES)
def test_published_cases(conv, exact, t, r, s, inp, out, tol):
    h = Helmert(t, np.array(r) * ARCSEC, s * 1e-6, conv, exact)
    assert np.linalg.norm(h.apply(inp) - np.array(out)) < tol


def test_exact_matrix_differs_from_small_angle_on_kms_case():
    # PROJ KMStrans2: the small-angle matrix is ~2e-5 m off (the oracle's negative test)
    t, r, s = [-81.0703, -89.3603, -115.7526], np.array([-0.48488, -0.02436, -0.41321]) * ARCSEC, -0.540645e-6
    inp = [3494994.3012, 1056601.9725, 5212382.1666]
    out = np.array([3494909.84026368, 1056506.78938633, 5212265.66699761])
    assert np.linalg.norm(Helmert(t, r, s, "cf", False).apply(inp) - out) > 1e-5
    assert np.linalg.norm(Helmert(t, r, s, "cf", True).apply(inp) - out) < 1e-7


def test_molodensky_badekas_epsg_1034():
    # IOGP GN 7-2 / EPSG 1034 (La Canoa -> REGVEN), published to cm
    h = Helmert([-270.933, 115.599, -360.226], np.array([-5.266, -1.238, 2.381]) * ARCSEC, -5.109e-6, "cf",
                pivot=[2464351.59, -5783466.61, 974809.81])
    out = h.apply([2550408.96, -5749912.26, 1054891.11])
    assert np.linalg.norm(out - [2550138.45, -5749799.87, 1054530.82]) < 0.01
    # the oracle's independent numpy value
    assert out == pytest.approx([2550138.455308, -5749799.870308, 1054530.814999], abs=1e-6)


def test_time_dependent_cases():
    # PROJ more_builtins.gie, ITRF2000 -> ITRF93 at Onsala (position vector, rates per year)
    base = Helmert([0.0127, 0.0065, -0.0209], np.array([-0.00039, 0.0008, -0.00114]) * ARCSEC, 0.00195e-6, "pv")
    rates = ([-0.0029, -0.0002, -0.0006], np.array([-0.00011, -0.00019, 7e-05]) * ARCSEC, 1e-05 * 1e-6)
    inp = [3370658.378, 711877.314, 5349787.086]
    h = base.at_epoch(*rates, t0=1988.0, epoch=2017.0)
    assert np.linalg.norm(h.apply(inp) - [3370658.1889, 711877.4237, 5349787.1243]) < 3e-5
    h = base.at_epoch(*rates, t0=1988.0, epoch=2018.0)
    assert np.linalg.norm(h.apply(inp) - [3370658.18087, 711877.4275, 5349787.12648]) < 1e-4
    # EPSG 1053 example (ITRF2008 -> GDA94): the published output is itself 12/9/3 mm off;
    # compare with the straightforward evaluation the oracle records.
    rot = np.array([0.0004254, -0.0022578, -0.0024015]) * ARCSEC
    base = Helmert([-0.08468, -0.01942, 0.03201], rot, 0.00971e-6, "pv")
    h = base.at_epoch([0.00142, 0.00134, 0.0009], np.array([-0.0015461, -0.001182, -0.0011551]) * ARCSEC,
                      0.000109e-6, t0=1994.0, epoch=2013.9)
    out = h.apply([-3789470.702, 4841770.411, -1690893.95])
    assert out == pytest.approx([-3789469.99616, 4841770.69345, -1690895.10602], abs=1e-5)
    # GDA2020 Technical Manual: ITRF2014@2018 -> GDA2020, exact, rotation rates only
    base = Helmert([0, 0, 0], [0, 0, 0], 0.0, "cf", True)
    h = base.at_epoch([0, 0, 0], np.array([0.00150379, 0.00118346, 0.00120716]) * ARCSEC, 0.0, t0=2020.0, epoch=2018.0)
    got = h.apply([-4052052.6588, 4212835.9938, -2545104.6946])
    assert np.linalg.norm(got - [-4052052.7373, 4212835.9835, -2545104.5867]) < 4e-5


@pytest.mark.parametrize("conv", ["pv", "cf"])
@pytest.mark.parametrize("exact", [False, True])
def test_estimate_recovers_parameters_at_geocentric_scale(conv, exact):
    rng = np.random.default_rng(4)
    X = rng.normal(size=(12, 3)) * 1e5 + [3.6e6, 2.5e5, 5.2e6]
    truth = Helmert([12.3, -4.5, 6.7], np.array([0.8, -1.2, 2.1]) * ARCSEC, 3.4e-6, conv, exact)
    est = estimate(X, truth.apply(X), conv, exact)
    assert est.t == pytest.approx(truth.t, abs=1e-6)
    assert est.r == pytest.approx(truth.r, abs=1e-13)
    assert est.s == pytest.approx(truth.s, abs=1e-13)


def test_conventions_are_transposes_and_convertible():
    r = np.array([1e-5, -2e-5, 3e-5])
    assert rotation_matrix(r, "cf") == pytest.approx(rotation_matrix(r, "pv").T)
    h = Helmert([1, 2, 3], r, 1e-6, "pv")
    X = np.array([[6.3e6, 1e5, 2e5]])
    assert h.with_convention("cf").apply(X) == pytest.approx(h.apply(X), abs=1e-9)


def test_bad_inputs():
    with pytest.raises(InputError):
        Helmert([0, 0, 0], [0, 0, 0], 0, "xx")
    with pytest.raises(GeometryError):
        estimate(np.zeros((2, 3)), np.zeros((2, 3)))
    line = np.outer(np.arange(5.0), [1, 2, 3])
    with pytest.raises(GeometryError, match="collinear"):
        estimate(line, line)
