"""The `adjust` step kind and the shipped `network-adjustment` recipe run through `fieldcal run`
on a simulated campaign with known truth (docs/network.md, docs/step-kinds.md)."""

import json

import numpy as np
import pytest

from fieldcal.cli import main
from fieldcal.core.bestfit import fit
from fieldcal.core.instrument import SIGMA_KEYS
from fieldcal.procedure.kinds.adjust import AdjustStep
from fieldcal.sim.network import simulate_network
from fieldcal.store import Store

POINTS = [f"P{j + 1:02d}" for j in range(8)]


def _campaign(tmp_path, blunder_mm=0.0, model="leica-at500"):
    net, truth = simulate_network(3, 8, seed=5, hall_mm=(12000.0, 8000.0, 3000.0))
    folder = tmp_path / "net"
    (folder / "exports").mkdir(parents=True)
    stations = []
    for i, spec in enumerate(net.stations):
        sel = np.flatnonzero(net.shots.station == i)
        rows = ["name,x,y,z"]
        for n, k in enumerate(sel):
            x, y, z = net.shots.xyz[k]
            if i == 1 and n == 3:
                x += blunder_mm
            rows.append(f"{POINTS[net.shots.point[k]]},{x:.6f},{y:.6f},{z:.6f}")
        (folder / "exports" / f"st{i + 1}.csv").write_text("\n".join(rows) + "\n")
        stations.append(f"      {spec.name}: {{levelled: true, exports: [exports/st{i + 1}.csv], format: csv, "
                        f"units: mm}}")
    (folder / "campaign.yaml").write_text(
        f"campaign: NET-1\nsite: hall\noperator: {{id: x, name: X Y}}\ninstrument: {{model: {model}, serial: '1'}}\n"
        "procedures:\n  - run: network-adjustment\n    stations:\n" + "\n".join(stations) + "\n")
    return folder, truth


def _run(folder, capsys):
    rc = main(["run", str(folder), "--json"])
    return rc, json.loads(capsys.readouterr().out)


def test_network_recipe_publishes_the_adjusted_field_with_its_covariance(tmp_path, capsys):
    folder, truth = _campaign(tmp_path)
    rc, out = _run(folder, capsys)
    assert rc == 0, out
    field = out["fields"]["network"]
    assert sorted(field) == POINTS
    with Store.open(folder / "fieldcal.db") as st:
        prov = st.field_provenance("network")
    cov = prov["covariance_mm2"]
    assert set(cov) == set(POINTS) and prov["global_test"]["outcome"] == "pass" and prov["removed"] == []
    assert prov["datum"] == {"kind": "free", "points": ["P01", "P02", "P03", "P04"]}
    # the truth moved into the free datum (4-DOF fit over the datum points), then Mahalanobis
    est = np.array([field[p] for p in POINTS])
    T = fit(POINTS[:4], truth.points[:4], est[:4], up=[0, 0, 1]).transform
    e = est - T.apply(truth.points)
    m2 = [float(e[j] @ np.linalg.solve(np.array(cov[p]), e[j])) for j, p in enumerate(POINTS)]
    assert max(m2) < 25 and np.abs(e).max() < 0.1
    # run --json states it beside the fields, in the form of the seed methods' fields
    unc = out["uncertainty"]["network"]
    assert set(unc) == set(POINTS) and np.allclose(unc["P05"]["cov"], cov["P05"])
    assert np.allclose(unc["P05"]["sigma"], np.sqrt(np.diag(cov["P05"])))
    # a rerun reuses every step and publishes the same field
    rc, again = _run(folder, capsys)
    assert rc == 0 and again["fields"]["network"] == field


def test_a_blunder_in_the_campaign_is_removed_and_named(tmp_path, capsys):
    folder, _ = _campaign(tmp_path, blunder_mm=0.1)
    rc, out = _run(folder, capsys)
    assert rc == 0
    with Store.open(folder / "fieldcal.db") as st:
        prov = st.field_provenance("network")
    assert [(r["station"], r["point"]) for r in prov["removed"]] == [("ST2", "P04")]


def test_a_campaign_instrument_without_stated_uncertainty_is_refused(tmp_path, capsys):
    folder, _ = _campaign(tmp_path, model="Leica AT901")
    rc = main(["run", str(folder), "--json"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2
    assert err[0].startswith("error: ") and "no uncertainty is stated for instrument 'Leica AT901'" in err[0]


def test_a_level_sigma_parameter_makes_level_observed_stations(tmp_path, capsys):
    folder, _ = _campaign(tmp_path)
    p = folder / "campaign.yaml"
    p.write_text(p.read_text().replace("  - run: network-adjustment\n",
                                       "  - run: network-adjustment\n    parameters: {sigma_level_arcsec: 1.0}\n"))
    rc, out = _run(folder, capsys)
    assert rc == 0
    with Store.open(folder / "fieldcal.db") as st:
        prov = st.field_provenance("network")
    assert {s["kind"] for s in prov["stations"].values()} == {"level-observed"}
    assert prov["instrument"]["sigma_level_arcsec"] == pytest.approx(1.0)


def test_the_adjust_step_takes_every_instrument_sigma_key():
    assert set(SIGMA_KEYS) <= set(AdjustStep.model_fields)
