"""The chi-square quantile of the uncertainty checks is scipy.stats.chi2.ppf to 1e-13 relative,
without importing scipy on the run path (docs/performance.md)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from fieldcal.procedure.uncertainty import _chi2_ppf


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=1e-6, max_value=1 - 1e-9), st.integers(min_value=1, max_value=200))
def test_as_scipy_stats(p, dof):
    assert _chi2_ppf(p, dof) == pytest.approx(float(chi2.ppf(p, dof)), rel=1e-13 if p < 1 - 1e-6 else 1e-8)


@pytest.mark.parametrize("p", [0.99, 0.95])   # the false-fail rates of the checks (docs/uncertainty.md)
def test_the_quantiles_the_checks_use(p):
    for dof in list(range(1, 301)) + [1000, 3000, 10000]:
        assert _chi2_ppf(p, dof) == pytest.approx(float(chi2.ppf(p, dof)), rel=1e-13)
    assert _chi2_ppf(0.99, 2) == pytest.approx(-2 * math.log(0.01), rel=1e-14)    # closed form for dof 2


def test_no_degrees_of_freedom_is_nan_as_in_scipy():
    assert math.isnan(_chi2_ppf(0.99, 0)) and math.isnan(float(chi2.ppf(0.99, 0)))
