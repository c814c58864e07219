"""The chi-square quantile of the uncertainty checks is scipy.stats.chi2.ppf to the bit,
without importing scipy.stats on the run path (docs/performance.md)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from fieldcal.procedure.uncertainty import _chi2_ppf


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=1e-6, max_value=1 - 1e-9), st.integers(min_value=1, max_value=200))
def test_same_bits_as_scipy_stats(p, dof):
    assert _chi2_ppf(p, dof) == float(chi2.ppf(p, dof))


def test_no_degrees_of_freedom_is_nan_as_in_scipy():
    assert math.isnan(_chi2_ppf(0.99, 0)) and math.isnan(float(chi2.ppf(0.99, 0)))
