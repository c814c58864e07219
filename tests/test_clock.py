"""The one clock (fieldcal/store/audit.py utc_now): microseconds for the store, whole seconds
for signatures and keys."""

import re

from fieldcal.store.audit import utc_now, whole_seconds


def test_one_clock_in_two_precisions():
    micro = utc_now()
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{6}Z", micro)
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", utc_now(whole_seconds=True))
    assert whole_seconds(micro) == micro[:19] + "Z"
