"""Standard-library quantiles used by the network statistics, against scipy.stats."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as sps

from fieldcal.core.network import distributions as d


@settings(max_examples=60, deadline=None)
@given(q=st.floats(1e-12, 0.5), dof=st.integers(1, 200000))
def test_chi2_quantiles(q, dof):
    assert d.chi2_isf(q, dof) == pytest.approx(sps.chi2.isf(q, dof), rel=1e-9)
    assert d.chi2_ppf(q, dof) == pytest.approx(sps.chi2.ppf(q, dof), rel=1e-9, abs=1e-300)


@settings(max_examples=60, deadline=None)
@given(q=st.floats(1e-12, 0.49), dof=st.integers(1, 200000))
def test_t_quantiles(q, dof):
    assert d.t_isf(q, dof) == pytest.approx(sps.t.isf(q, dof), rel=1e-8)


def test_normal_and_the_95_percent_ellipsoid_factor():
    assert d.norm_isf(1e-7) == pytest.approx(sps.norm.isf(1e-7), rel=1e-12)
    from fieldcal.core.network.stats import K95_3D

    assert K95_3D == pytest.approx(2.7954834829151074, rel=1e-12)   # sqrt(chi2_3(0.95)), scipy 1.17
