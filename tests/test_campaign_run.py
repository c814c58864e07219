"""The engine on simulated campaigns with known truth (docs/step-kinds.md)."""

import json

import numpy as np

from fieldcal.app import seedhall
from fieldcal.cli import main
from fieldcal.sim.site import NoiseSpec
from tests.campaign_helpers import make_campaign, seed_site, with_station

INNER = {n: np.array(v) for n, v in seedhall.INNER_ERS_MM.items()}
OUTER = {n: np.array(v) for n, v in seedhall.OUTER_ERS_MM.items()}


def run_json(folder, capsys, *extra):
    rc = main(["run", str(folder), "--json", *extra])
    return rc, json.loads(capsys.readouterr().out)


def test_noise_free_campaign_recovers_truth_exactly(tmp_path, capsys):
    site = seed_site(noise=NoiseSpec(model="none"))
    folder = make_campaign(tmp_path, site)
    rc, out = run_json(folder, capsys)
    assert rc == 0 and out["outcome"] in ("pass", "warn")  # warn: the seed hull containment (Abbe)
    for n, p in OUTER.items():
        assert np.abs(np.array(out["fields"]["external"][n]) - p).max() < 1e-6
    for field in ("inner/multipoint", "inner/two-point-level", "inner/two-station"):
        for n, p in INNER.items():
            assert np.abs(np.array(out["fields"][field][n]) - p).max() < 5e-6, (field, n)  # exports carry 1e-6 mm
    for pts in out["consistency"].values():
        for v in pts.values():
            assert max(map(abs, v["mean_diff"])) < 5e-6 and max(v["max_diff"]) < 5e-6


def test_each_method_recovers_inner_ers_within_noise(tmp_path, capsys):
    rc, out = run_json(make_campaign(tmp_path, seed_site(seed=6)), capsys)
    assert rc == 0
    for field in ("inner/multipoint", "inner/two-point-level", "inner/two-station"):
        err = max(np.abs(np.array(out["fields"][field][n]) - p).max() for n, p in INNER.items())
        assert err < 0.1, (field, err)  # AT901 class over 3-8 m, mean of 3 rounds
    json_keys = {"campaign", "steps", "fields", "consistency"}
    assert json_keys <= set(out)
    step = out["steps"][0]
    assert {"procedure", "id", "outcome", "message"} <= set(step)
    p1 = out["consistency"]["multipoint"]["P1"]
    assert len(p1["mean_diff"]) == 3 and len(p1["max_diff"]) == 3 and p1["outcome"] in ("pass", "fail")


def test_rerun_resumes_and_gives_identical_results(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    _, first = run_json(folder, capsys)
    rc, second = run_json(folder, capsys)
    assert rc == 0
    assert all(s["reused"] for s in second["steps"])
    assert second["fields"] == first["fields"] and second["consistency"] == first["consistency"]
    rc, third = run_json(folder, capsys, "--redo", "external-field:frame-out")
    assert not [s for s in third["steps"] if s["id"] == "frame-out" and s["procedure"] == "external-field"][0]["reused"]
    assert third["fields"] == first["fields"]
    assert main(["run", str(folder), "--redo", "no-such-step"]) == 2


def test_bad_round_is_a_failure_not_a_crash(tmp_path, capsys):
    site = with_station(seed_site(seed=6), "external-field", "OUT", bad_round=2, bad_offset_mm=0.5)
    rc, out = run_json(make_campaign(tmp_path, site), capsys)
    assert rc == 1 and out["outcome"] == "fail"
    avg = [s for s in out["steps"] if s["procedure"] == "external-field" and s["id"] == "average-out"][0]
    assert avg["outcome"] == "fail" and "over tolerance" in avg["message"]


def test_failed_fit_is_reported(tmp_path, capsys):
    site = with_station(seed_site(seed=6), "inner-field-multipoint", "IN", bad_round=1, bad_offset_mm=0.6)
    rc, out = run_json(make_campaign(tmp_path, site), capsys)
    assert rc == 1
    loc = [s for s in out["steps"] if s["id"] == "locate-in"][0]
    assert loc["outcome"] == "fail" and "RMS" in loc["message"]


def test_inconsistent_field_is_detected(tmp_path, capsys):
    # the station inside claims to be levelled but is tilted by 0.01 deg: method 2's field tilts
    site = with_station(seed_site(seed=6, noise=NoiseSpec(model="none")), "inner-field-two-point-level", "IN",
                        rotation_zxy_deg=[-20.0, 0.01, 0.0])
    rc, out = run_json(make_campaign(tmp_path, site), capsys)
    assert rc == 1
    cons = out["consistency"]
    assert all(v["outcome"] == "pass" for v in cons["multipoint"].values())
    assert any(v["outcome"] == "fail" for v in cons["two-point-level"].values())


def test_status_and_verify(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    assert main(["campaign", "status", str(folder), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert {s["outcome"] for s in st["steps"]} == {"pending"}
    main(["run", str(folder), "--json"])
    capsys.readouterr()
    assert main(["campaign", "status", str(folder), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert "pending" not in {s["outcome"] for s in st["steps"]} and st["fields"]["external"] == 4
    assert main(["campaign", "verify", str(folder), "--json"]) == 0
    v = json.loads(capsys.readouterr().out)
    assert v["valid"] and v["problems"] == [] and v["observations"] > 0


def test_campaign_new_template_is_valid_yaml_with_the_contract_keys(tmp_path, capsys):
    import yaml

    assert main(["campaign", "new", str(tmp_path / "c")]) == 0
    data = yaml.safe_load((tmp_path / "c" / "campaign.yaml").read_text())
    assert {"campaign", "site", "operator", "instrument", "procedures"} <= set(data)
    assert data["procedures"][0]["stations"]["OUT"]["levelled"] is True
    assert main(["campaign", "new", str(tmp_path / "c")]) == 2  # never overwrites


def test_batch_one_failure_does_not_stop_others(tmp_path, capsys):
    good = make_campaign(tmp_path, seed_site(seed=6), "good")
    bad = tmp_path / "broken"
    bad.mkdir()
    (bad / "campaign.yaml").write_text("campaign: X\nnot valid: [\n")
    rc = main(["batch", str(good), str(bad), str(good), "--jobs", "2", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert [c["outcome"] for c in out["campaigns"]] == ["warn", "error", "warn"]  # warn: containment
    assert "campaign.yaml:3:1: not valid YAML" in out["campaigns"][1]["message"]


def test_station_self_calibration_recipe_runs_and_reports(tmp_path, capsys):
    import itertools

    from openpyxl import load_workbook

    P = {"M1": [0, 0, 0], "M2": [5000, 0, 0], "M3": [2500, 4330.127, 0], "M4": [2500, 1443.376, 4082.483]}
    rng = np.random.default_rng(3)
    folder = tmp_path / "mlat"
    (folder / "exports").mkdir(parents=True)
    rows = ["from,to,distance,sigma"]
    for a, b in itertools.combinations(P, 2):
        for _ in range(3):
            d = np.linalg.norm(np.subtract(P[a], P[b])) + rng.normal(scale=0.01)
            rows.append(f"{a},{b},{d:.5f},0.01")
    (folder / "exports" / "d.csv").write_text("\n".join(rows) + "\n")
    (folder / "campaign.yaml").write_text(
        "campaign: MLAT-1\nsite: lab\noperator: {id: x, name: X Y}\ninstrument: {model: LT, serial: '1'}\n"
        "procedures:\n  - run: station-self-calibration\n    stations:\n      SYS: {distances: exports/d.csv}\n")
    rc, out = run_json(folder, capsys)
    assert rc == 0
    st = out["fields"]["multilateration/stations"]
    assert st["M1"] == [0.0, 0.0, 0.0] and st["M2"][1:] == [0.0, 0.0] and st["M3"][2] == 0.0 and st["M4"][2] > 0
    for n, p in P.items():  # the simulated layout is already in the 3-2-1 datum
        assert np.abs(np.array(st[n]) - p).max() < 0.05
    # the published stations carry the adjustment's covariance (M1 is the datum: zero)
    unc = out["uncertainty"]["multilateration/stations"]
    assert unc["M1"]["sigma"] == [0.0, 0.0, 0.0] and unc["M4"]["sigma"][2] > 0
    assert main(["report", str(folder), "-o", str(tmp_path / "r.xlsx")]) == 0
    capsys.readouterr()
    ws = load_workbook(tmp_path / "r.xlsx")["Self-calibration"]
    text = [c for row in ws.iter_rows(values_only=True) for c in row if isinstance(c, str)]
    assert any("rigorous propagation" in t for t in text) and any("sequential propagation" in t for t in text)
    assert any(t.startswith("mean edge") for t in text)  # the layout verdict
    assert sum(1 for t in text if t.startswith("M1-M2")) == 3  # every repeated distance has its residual


def test_four_stations_with_single_distances_have_no_redundancy(tmp_path, capsys):
    import itertools

    P = {"M1": [0, 0, 0], "M2": [5000, 0, 0], "M3": [2500, 4330.127, 0], "M4": [2500, 1443.376, 4082.483]}
    folder = tmp_path / "mlat"
    (folder / "exports").mkdir(parents=True)
    rows = ["from,to,distance,sigma"] + [f"{a},{b},{np.linalg.norm(np.subtract(P[a], P[b])) + 0.3:.5f},0.01"
                                         for a, b in itertools.combinations(P, 2)]   # all 0.3 mm long
    (folder / "exports" / "d.csv").write_text("\n".join(rows) + "\n")
    (folder / "campaign.yaml").write_text(
        "campaign: MLAT-2\nsite: lab\noperator: {id: x, name: X Y}\ninstrument: {model: LT, serial: '1'}\n"
        "procedures:\n  - run: station-self-calibration\n    stations:\n      SYS: {distances: exports/d.csv}\n")
    rc, out = run_json(folder, capsys)
    assert rc == 0 and out["outcome"] == "warn"
    step = next(s for s in out["steps"] if s["kind"] == "selfcal")
    assert step["outcome"] == "warn" and "no redundancy: the residuals cannot test the distances" in step["message"]


def test_corrected_round_in_campaign_yaml_is_reimported(tmp_path, capsys):
    import yaml

    site = with_station(seed_site(seed=6), "external-field", "OUT", bad_round=2, bad_offset_mm=0.5)
    folder = make_campaign(tmp_path, site)
    rc, _ = run_json(folder, capsys)
    assert rc == 1
    # the operator remeasures round 2 and lists the corrected export in its place
    good = make_campaign(tmp_path, seed_site(seed=6), "good")
    fixed = folder / "exports" / "external-field-out-r2b.txt"
    fixed.write_bytes((good / "exports" / "external-field-out-r2.txt").read_bytes())
    manifest = folder / "campaign.yaml"
    data = yaml.safe_load(manifest.read_text())
    data["procedures"][0]["stations"]["OUT"]["exports"][1] = "exports/external-field-out-r2b.txt"
    manifest.write_text(yaml.safe_dump(data, sort_keys=False))
    rc, out = run_json(folder, capsys)
    _, ref = run_json(good, capsys)
    assert rc == 0
    assert out["fields"]["external"] == ref["fields"]["external"]
    from fieldcal.store import Store

    with Store.open(folder / "fieldcal.db") as st:
        all_imports = st.imports(procedure="external-field", station="OUT", include_superseded=True)
        assert len(all_imports) == 5  # r1 r2 r3, then r2b r3 again: nothing deleted
        assert sum(1 for i in all_imports if i.superseded_by is not None) == 2
        assert st.verify() == []


def test_changed_units_reimport(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    _, first = run_json(folder, capsys)
    manifest = folder / "campaign.yaml"
    manifest.write_text(manifest.read_text().replace("units: mm", "units: m", 1))
    rc, out = run_json(folder, capsys)
    assert rc == 1  # read as metres the inner field is 1000 x too large: no longer consistent
    e5 = np.array(out["fields"]["inner/two-point-level"]["ERS5"])
    assert np.linalg.norm(e5 - first["fields"]["inner/two-point-level"]["ERS5"]) > 1000.0
    assert out["fields"]["external"] == first["fields"]["external"]  # other stations untouched
    manifest.write_text(manifest.read_text().replace("units: m", "units: mm", 1))
    rc, back = run_json(folder, capsys)
    assert rc == 0 and back["fields"] == first["fields"]


def test_origin_is_shared_by_the_campaign(tmp_path, capsys):
    import yaml

    site = seed_site(seed=6)
    folder = make_campaign(tmp_path, site)
    manifest = folder / "campaign.yaml"
    data = yaml.safe_load(manifest.read_text())
    data["procedures"][0]["parameters"]["origin"] = [4000.0, 0.0, 5000.0]  # outside only
    manifest.write_text(yaml.safe_dump(data, sort_keys=False))
    rc, out = run_json(folder, capsys)
    assert rc == 0  # methods 2 and 3 take the origin set for external-field
    cons = out["consistency"]
    assert max(max(map(abs, v["mean_diff"])) for m in cons.values() for v in m.values()) < 0.1
    data["procedures"][2]["parameters"]["origin"] = [3000.0, 0.0, 5000.0]  # a contradiction
    manifest.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["run", str(folder)]) == 2
    assert "origin: [3000.0, 0.0, 5000.0] differs from [4000.0, 0.0, 5000.0]" in capsys.readouterr().err


def test_redo_ambiguous_and_unknown_change_nothing(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    run_json(folder, capsys)
    assert main(["run", str(folder), "--redo", "average-out"]) == 2
    assert "several procedures" in capsys.readouterr().err
    assert main(["run", str(folder), "--redo", "external-field:frame-out", "--redo", "nope"]) == 2
    capsys.readouterr()
    rc, out = run_json(folder, capsys)
    assert all(s["reused"] for s in out["steps"])  # the rejected --redo retired nothing


def test_units_not_stated_hint_names_the_campaign_yaml_key(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    manifest = folder / "campaign.yaml"
    manifest.write_text(manifest.read_text().replace("      units: mm\n", "", 1))
    assert main(["run", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "does not state its units" in err and "--units" not in err
    assert "state them in campaign.yaml under the station: IN: {units: mm}" in err


def test_a_round_lacking_points_shows_the_names_it_found(tmp_path, capsys):
    folder = make_campaign(tmp_path, seed_site(seed=6))
    r2 = folder / "exports" / "external-field-out-r2.txt"
    r2.write_text(r2.read_text().replace(",  ERS3,", ",  ERS-3,"))
    assert main(["run", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "station OUT: round 2 lacks ERS3; the names found in round 2: ERS-3, ERS1, ERS2, ERS4, TB1, TB2" in err
