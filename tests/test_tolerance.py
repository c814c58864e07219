"""The three-state rule and the outcome vocabulary: one definition (fieldcal/core/tolerance.py)."""

from hypothesis import given
from hypothesis import strategies as st

from fieldcal.core.tolerance import (
    OUTCOMES,
    VERDICTS,
    WARN_FRACTION,
    Tolerance,
    is_failure,
    judge,
    judge_limit,
    worst,
    worst_verdict,
)
from fieldcal.store import OUTCOMES as STORED_OUTCOMES

values = st.floats(0, 10, allow_nan=False)
limits = st.floats(1e-6, 10, allow_nan=False)


def test_the_rule_at_its_edges():
    assert judge_limit(1.0, 1.0) == "warn"  # at the limit: within it, over 0.8 x it
    assert judge_limit(1.0 + 1e-12, 1.0) == "fail"
    assert judge_limit(WARN_FRACTION, 1.0) == "pass"
    assert judge_limit(0.81, 1.0) == "warn" and judge_limit(0.79, 1.0) == "pass"


@given(values, limits)
def test_judge_of_one_limit_is_judge_limit(v, lim):
    assert judge(Tolerance(max_mm=lim), max_abs=v) == judge_limit(v, lim)


@given(values, values, limits, limits)
def test_judge_of_two_limits_is_the_worst_of_each(rms, mx, rms_tol, max_tol):
    assert judge(Tolerance(rms_tol, max_tol), rms=rms, max_abs=mx) == worst(judge_limit(rms, rms_tol),
                                                                         judge_limit(mx, max_tol))


def test_outcome_order_and_vocabulary():
    assert OUTCOMES == STORED_OUTCOMES  # the store's CHECK constraint holds the same words
    assert worst() == "pass" and worst("pass", "error", "warn") == "error" and worst("warn", "fail") == "fail"
    assert [o for o in VERDICTS if o in OUTCOMES] == list(OUTCOMES)
    assert worst_verdict("warn", "incomplete") == "incomplete" and worst_verdict("incomplete", "fail") == "fail"
    assert [is_failure(o) for o in OUTCOMES] == [False, False, True, True]
