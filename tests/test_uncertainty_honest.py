"""The stated uncertainty is honest: over many simulated campaigns (noise drawn from the same
instrument model the campaign states), the squared Mahalanobis distance of each published point
from the truth averages 3 (chi-square with 3 degrees of freedom), within its sampling error.
"""

import numpy as np

from fieldcal.app import seedhall
from fieldcal.app.campaigns import run
from tests.campaign_helpers import make_campaign, seed_site

TRUTH = {**seedhall.OUTER_ERS_MM, **seedhall.INNER_ERS_MM}
N_CAMPAIGNS = 40


def test_mean_squared_mahalanobis_is_three(tmp_path):
    site = seed_site()
    site = site.model_copy(update={"procedures": [p for p in site.procedures if p.run != "consistency-check"],
                                   "stations": [s for s in site.stations if s.procedure != "consistency-check"]})
    per_campaign, joint = [], []
    for k in range(N_CAMPAIGNS):
        report = run(make_campaign(tmp_path, site.model_copy(update={"seed": 500 + k}), name=f"c{k}"))
        d2 = []
        assert set(report.uncertainty) == set(report.fields) == {
            "external", "inner/multipoint", "inner/two-point-level", "inner/two-station"}
        for field, pts in report.fields.items():
            unc = report.uncertainty[field]
            for p, xyz in pts.items():
                e = np.array(xyz) - np.array(TRUTH[p])
                c = np.array(unc[p]["cov"])
                assert np.allclose(np.sqrt(np.diag(c)), unc[p]["sigma"])
                d2.append(float(e @ np.linalg.solve(c, e)))
        per_campaign.append(np.mean(d2))
        joint.extend(d2)
    m = float(np.mean(per_campaign))
    se = float(np.std(per_campaign, ddof=1) / np.sqrt(N_CAMPAIGNS))
    print(f"mean d2 {m:.3f} +- {se:.3f}")
    assert abs(m - 3.0) < 4 * se, (m, se)
    assert se < 0.6  # the test has power: a covariance off by a factor 2 moves m by 3
