"""Fit geometry: a near-collinear best fit predicts large errors away from its points
(fieldcal.core.conditioning), checked against a Monte Carlo of the fit itself."""

from __future__ import annotations

import json

import numpy as np

from fieldcal.cli import main
from fieldcal.core.bestfit import fit
from fieldcal.core.conditioning import COND_WARN, conditioning, of_fit

LINE = np.array([[0, 0, 0], [3333, 1.0, 0], [6667, -1.0, 0.5], [10000, 0, -0.5]], float)  # 1 mm off 10 m
TARGET = np.array([[5000.0, 2000.0, 0.0]])                                                  # 2 m off the line
RIGID = ("tx", "ty", "tz", "rx", "ry", "rz")


def test_prediction_matches_a_monte_carlo_of_the_fit():
    c = conditioning(LINE, ["T"], TARGET, RIGID)
    assert c.condition > COND_WARN and c.warns()
    rng = np.random.default_rng(7)
    err = []
    for _ in range(3000):
        r = fit(list("ABCD"), LINE + rng.normal(0.0, c.sigma_mm, LINE.shape), LINE)
        err.append(np.linalg.norm(r.transform.apply(TARGET)[0] - TARGET[0]))
    mc = float(np.sqrt(np.mean(np.square(err))))
    assert abs(c.predicted_mm - mc) / mc < 0.08        # first order vs 3000 trials (~3 % sampling error)
    assert c.predicted_mm > 5.0                       # millimetres, from 0.01 mm point errors


def test_well_spread_points_are_not_flagged():
    good = np.array([[0, 0, 0], [5000, 0, 0], [0, 5000, 0], [0, 0, 3000]], float)
    c = conditioning(good, ["T"], TARGET, RIGID)
    assert c.condition < 10 and not c.warns(0.1) and c.predicted_mm < 0.05


def test_of_fit_uses_the_fit_residuals_and_frame():
    rng = np.random.default_rng(3)
    meas = LINE + rng.normal(0, 0.02, LINE.shape)
    r = fit(list("ABCD"), meas, LINE)
    c = of_fit(r, LINE, ["T"], TARGET)
    assert c.sigma_mm >= 0.01 and c.worst_point == "T" and c.warns(0.1)


def test_fit_cli_shows_the_transform_redundancy_and_the_warning(tmp_path, capsys):
    (tmp_path / "nom.csv").write_text("name,x,y,z\n" + "".join(f"{n},{x},{y},{z}\n" for n, (x, y, z)
                                                                 in zip("ABCD", LINE)))
    meas = LINE + np.array([[0.01, 0, 0], [0, 0.01, 0], [0, 0, -0.01], [0, 0.005, 0]])
    (tmp_path / "meas.csv").write_text("name,x,y,z\n" + "".join(f"{n},{x},{y},{z}\n" for n, (x, y, z)
                                                                  in zip("ABCD", meas)) + "T,5000,2000,0\n")
    rc = main(["fit", str(tmp_path / "nom.csv"), str(tmp_path / "meas.csv"), "--max-tol", "0.1"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "transform (measured -> nominals): p_nominal = s R p_measured + t" in out
    assert "rotation as Euler Z-Y-X (intrinsic, R = Rz(a) Ry(b) Rx(c))" in out and "  t = " in out
    assert "redundancy 6" in out and " dof " not in out
    assert "warning: ill-conditioned fit geometry (condition" in out and "predicted error at T" in out
    assert out.count("WARN") >= 1
    rc = main(["fit", str(tmp_path / "nom.csv"), str(tmp_path / "meas.csv"), "--max-tol", "0.1", "--json"])
    j = json.loads(capsys.readouterr().out)
    assert j["outcome"] == "warn" and j["redundancy"] == j["dof"] == 6 and j["warnings"]
    assert j["conditioning"]["worst_point"] == "T" and j["conditioning"]["predicted_mm"] > 1.0
