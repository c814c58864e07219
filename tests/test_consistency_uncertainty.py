"""Consistency with uncertainty: En per method, the method-agreement table, and a levelled
station's level checked against the vertical of the field it is located on."""

import numpy as np
import pytest

from fieldcal.app.campaigns import run
from tests.campaign_helpers import make_campaign, seed_site, with_station


def only(site, procedures):
    return site.model_copy(update={"procedures": [p for p in site.procedures if p.run in procedures],
                                   "stations": [s for s in site.stations if s.procedure in procedures]})


def method_one_site(out_tilt_deg=0.0, seed=3):
    """Method 1 only; the inside station truly levelled and saying so; the outside station
    says levelled: true and is tilted by ``out_tilt_deg`` about its x axis."""
    site = only(seed_site(seed=seed), ("external-field", "inner-field-multipoint"))
    site = with_station(site, "inner-field-multipoint", "IN", rotation_zxy_deg=[37.0, 0.0, 0.0], level="levelled")
    return with_station(site, "external-field", "OUT", rotation_zxy_deg=[30.0, out_tilt_deg, 0.0])


def locate_in(report):
    return [s for s in report.steps if s.procedure == "inner-field-multipoint" and s.kind == "locate"][0]


def test_a_false_levelled_outside_is_caught_by_a_levelled_station_inside(tmp_path):
    honest = run(make_campaign(tmp_path, method_one_site(), "honest"))
    step = locate_in(honest)
    assert step.outcome in ("pass", "warn") and "level of IN vs the vertical of external" in step.message
    assert "agrees" in step.message
    # the located station carries its pose covariance, 6x6 per round
    pose = honest.details["inner-field-multipoint"]["locate-in"]["pose_covariance"]
    c = np.array(pose["per_round"][0])
    assert pose["stated"] and c.shape == (6, 6) and np.all(np.linalg.eigvalsh(c) > 0)
    # 10 arcsec off level (0.25 mm over 5 m) at the outside station, which says levelled: true
    bad = run(make_campaign(tmp_path, method_one_site(out_tilt_deg=10 / 3600), "bad"))
    step = locate_in(bad)
    assert step.outcome == "fail" and "FAILS" in step.message
    lc = bad.details["inner-field-multipoint"]["locate-in"]["level_check"]
    assert lc["angle_arcsec"] == pytest.approx(10.0, abs=4 * lc["u_arcsec"])
    assert lc["limit_arcsec"] < 10.0


def test_en_and_method_agreement_in_the_consistency_check(tmp_path):
    report = run(make_campaign(tmp_path, seed_site(seed=21), "ok"))
    cons = report.consistency
    for m in ("multipoint", "two-point-level", "two-station"):
        row = cons[m]["P1"]
        assert len(row["En"]) == 3 and len(row["u_in"]) == 3 and all(u > 0 for u in row["u_in"] + row["u_out"])
        # En as defined: |mean in - mean out| / sqrt(U_in^2 + U_out^2), U = 2 sigma
        U = 2 * np.hypot(row["u_in"], row["u_out"])
        assert np.allclose(row["En"], np.abs(row["mean_diff"]) / U)
    assert set(report.method_agreement) == {"two-point-level - multipoint", "two-station - multipoint",
                                            "two-station - two-point-level"}
    for pair in report.method_agreement.values():
        assert pair["joint"]["dof"] == 12 and pair["joint"]["outcome"] == "pass"


def test_method_agreement_names_the_method_that_disagrees(tmp_path):
    # method 2's station says levelled: true but is 15 arcsec off level: its field tilts
    site = with_station(seed_site(seed=21), "inner-field-two-point-level", "IN",
                        rotation_zxy_deg=[-20.0, 15 / 3600, 0.0])
    report = run(make_campaign(tmp_path, site, "tilted"))
    bad = {pair for pair, r in report.method_agreement.items() if r["joint"]["outcome"] == "fail"}
    assert bad == {"two-point-level - multipoint", "two-station - two-point-level"}
    msg = [s for s in report.steps if s.kind == "consistency"][0].message
    assert "methods disagree beyond their uncertainty" in msg and "two-point-level" in msg
    # per point, En shows where: the points far from M move most under a tilt
    rows = report.method_agreement["two-point-level - multipoint"]["points"]
    assert max(max(r["En"]) for r in rows.values()) > 1
