"""`fieldcal adjust` and `fieldcal export gama` on network.yaml files (docs/network.md)."""

import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from fieldcal.cli import main
from fieldcal.network.service import load_network
from fieldcal.sim.network import write_example

EXAMPLE = Path(__file__).resolve().parent.parent / "templates" / "network" / "network.yaml"
TOP_KEYS = {"network", "converged", "iterations", "sigma0", "dof", "global_test", "datum", "points", "stations",
            "observations", "outliers", "fieldcal_version"}


@pytest.fixture
def example(tmp_path):
    write_example(tmp_path)
    return tmp_path


def _edit(folder, old, new):
    p = folder / "network.yaml"
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new))
    return str(p)


def _json(capsys, argv):
    rc = main(argv)
    return rc, json.loads(capsys.readouterr().out)


def test_shipped_example_adjusts_with_the_json_contract(capsys, tmp_path):
    rc, out = _json(capsys, ["adjust", str(EXAMPLE), "--json", "--csv", str(tmp_path / "csv")])
    assert rc == 0
    assert set(out) >= TOP_KEYS
    assert out["converged"] is True and out["global_test"]["outcome"] == "pass"
    assert set(out["global_test"]) >= {"chi2", "lower", "upper", "outcome"}
    assert out["datum"] == {"kind": "free", "points": ["P01", "P02", "P03", "P04"], "reference_station": "ST1",
                            "defect": 4}
    p = out["points"]["P05"]
    assert set(p) >= {"xyz", "cov", "sigma", "ellipsoid_95", "stations"} and p["stations"] == 4
    assert np.allclose(np.sqrt(np.diag(p["cov"])), p["sigma"])
    s = out["stations"]["ST2"]
    assert set(s) >= {"position", "rotation", "levelled", "sigma_position", "sigma_rotation_arcsec"} and s["levelled"]
    o = out["observations"][0]
    assert set(o) >= {"station", "point", "kind", "residual", "w", "redundancy", "mdb", "outlier"}
    kinds = {o["kind"] for o in out["observations"]}
    assert kinds == {"hz", "v", "d", "dist"}
    assert sum(o["redundancy"] for o in out["observations"]) == pytest.approx(out["dof"], rel=1e-9)
    assert out["outliers"] == []
    rng = out["diagnostics"]["range"]
    assert len(rng) == 4 and sum(r["shots"] for r in rng) == 48
    assert all(0.3 < r["rms_w_d"] < 2.0 for r in rng)
    for name in ("points.csv", "stations.csv", "observations.csv"):
        assert (tmp_path / "csv" / name).stat().st_size > 100


def test_human_output_is_not_cut_when_piped(tmp_path):
    r = subprocess.run([sys.executable, "-m", "fieldcal", "adjust", str(EXAMPLE)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "…" not in r.stdout and "PASS" in r.stdout and "ST4" in r.stdout and "P12" in r.stdout


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX pipes")
def test_a_closed_pipe_is_not_a_failed_adjustment():
    # `fieldcal adjust network.yaml | head -1`: read one line, close the pipe; exit 0 as unpiped
    p = subprocess.Popen([sys.executable, "-m", "fieldcal", "adjust", str(EXAMPLE)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    first = p.stdout.readline()
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=300) == 0 and first.startswith(b"Network EXAMPLE-4"), err
    assert "Traceback" not in err and "internal error" not in err


def test_a_blunder_is_named_and_removed(example, capsys):
    p = example / "st3.csv"
    lines = p.read_text().splitlines()
    name, x, y, z = lines[5].split(",")
    lines[5] = f"{name},{float(x) + 0.08:.5f},{y},{z}"      # 80 um along x of ST3
    p.write_text("\n".join(lines) + "\n")
    rc, out = _json(capsys, ["adjust", str(example / "network.yaml"), "--json"])
    assert rc == 0
    assert [(o["station"], o["point"]) for o in out["outliers"]] == [("ST3", name)]
    rc, out = _json(capsys, ["adjust", str(example / "network.yaml"), "--json", "--no-snoop"])
    assert rc == 1 and any(o["outlier"] for o in out["observations"])


def test_cartesian_sigmas_weight_the_point(example):
    net0 = load_network(str(example / "network.yaml")).network
    p = example / "st4.csv"
    rows = p.read_text().splitlines()
    p.write_text("\n".join([rows[0] + ",sx,sy,sz"] + [r + ",0.05,0.05,0.05" for r in rows[1:]]) + "\n")
    net = load_network(str(example / "network.yaml")).network
    sel = net.shots.station == 3
    assert not np.allclose(net.shots.cov[sel], net0.shots.cov[sel])
    # an isotropic 0.05 mm point: its D sigma is 0.05 mm and its angle sigmas 0.05 mm / lever
    d = net.shots.hvd[sel, 2]
    assert np.allclose(np.sqrt(net.shots.cov[sel][:, 2, 2]), 0.05)
    assert np.allclose(np.sqrt(net.shots.cov[sel][:, 1, 1]), 0.05 / d)


@pytest.mark.parametrize("case", ["duplicate", "two-common", "unknown-datum", "no-converge", "unknown-model"])
def test_bad_networks_are_one_line_errors_exit_2(example, capsys, case):
    yaml_path = str(example / "network.yaml")
    if case == "duplicate":
        p = example / "st3.csv"
        rows = p.read_text().splitlines()
        p.write_text("\n".join(rows + [rows[2]]) + "\n")
        expect = "appears twice in one export"
    elif case == "two-common":
        p = example / "st4.csv"
        rows = p.read_text().splitlines()
        keep = [rows[0], rows[1], rows[2]] + [r.replace("P", "Q", 1) for r in rows[3:]]
        p.write_text("\n".join(keep) + "\n")
        expect = "station ST4 shares only 2 point(s)"
    elif case == "unknown-datum":
        _edit(example, "free: [P01, P02, P03, P04]", "free: [P01, P02, P99]")
        expect = "unknown datum point 'P99'"
    elif case == "no-converge":
        _edit(example, "distances: [scalebars.csv]", "distances: [scalebars.csv]\nmax_iterations: 1")
        expect = "did not converge"
    else:
        _edit(example, "{model: leica-at500}", "{model: leica-at999x}")
        expect = "no uncertainty is stated"
    rc = main(["adjust", yaml_path, "--json"])
    cap = capsys.readouterr()
    assert rc == 2 and cap.out == ""
    err = cap.err.strip().splitlines()
    assert err[0].startswith("error: ") and expect in err[0], err
    assert len(err) <= 2 and all(not e.startswith("Traceback") for e in err)


def _gama_obs(path):
    ns = {"g": "http://www.gnu.org/software/gama/gama-local"}
    root = ET.parse(path).getroot()
    obs = {}
    for o in root.iter(f"{{{ns['g']}}}obs"):
        for e in o:
            obs[(o.get("from"), e.get("to"), e.tag.split("}")[1])] = (float(e.get("val")), float(e.get("stdev")))
    return root, obs


def test_gama_export_is_well_formed_and_round_trips_the_observations(tmp_path):
    out = tmp_path / "net.xml"
    assert main(["export", "gama", str(EXAMPLE), "-o", str(out)]) == 0
    root, obs = _gama_obs(out)
    net = load_network(str(EXAMPLE)).network
    gon = 200 / np.pi
    assert len(obs) == 3 * len(net.shots) + len(net.distances)
    for k in range(len(net.shots)):
        st, pt = net.stations[net.shots.station[k]].name, net.point_names[net.shots.point[k]]
        hz, v, d = net.shots.hvd[k]
        assert obs[(st, pt, "direction")][0] == pytest.approx((hz * gon) % 400, abs=1e-11)
        assert obs[(st, pt, "z-angle")][0] == pytest.approx(v * gon, abs=1e-11)
        assert obs[(st, pt, "s-distance")][0] * 1000 == pytest.approx(d, abs=1e-7)
        assert obs[(st, pt, "s-distance")][1] == pytest.approx(np.sqrt(net.shots.cov[k, 2, 2]), rel=1e-10)
        assert obs[(st, pt, "direction")][1] == pytest.approx(np.sqrt(net.shots.cov[k, 0, 0]) * gon * 1e4, rel=1e-10)


def test_gama_export_refuses_a_6dof_station(example, capsys):
    _edit(example, "    units: mm\n    levelled: true\n  ST4", "    units: mm\n  ST4")
    rc = main(["export", "gama", str(example / "network.yaml"), "-o", str(example / "x.xml")])
    err = capsys.readouterr().err
    assert rc == 2 and "station ST3 is not levelled (6dof): gama-local has no tilt unknowns" in err
    assert not (example / "x.xml").exists()


@pytest.mark.skipif(shutil.which("gama-local") is None, reason="gama-local is not on PATH")
def test_gnu_gama_agrees_with_the_adjustment(tmp_path, capsys):
    xml = tmp_path / "net.xml"
    assert main(["export", "gama", str(EXAMPLE), "-o", str(xml)]) == 0
    capsys.readouterr()
    r = subprocess.run(["gama-local", str(xml), "--xml", str(tmp_path / "out.xml")], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rc, ours = _json(capsys, ["adjust", str(EXAMPLE), "--json", "--no-snoop"])
    root = ET.parse(tmp_path / "out.xml").getroot()
    ns = "{http://www.gnu.org/software/gama/gama-local-adjustment}"
    adj = root.find(f"{ns}coordinates/{ns}adjusted")
    diffs = []
    for p in adj:
        name = p.find(f"{ns}id").text
        xyz = [float(e.text) * 1000 for e in p if e.tag != f"{ns}id"]
        mine = ours["points"][name]["xyz"] if name in ours["points"] else ours["stations"][name]["position"]
        diffs.append(np.abs(np.array(xyz) - mine).max())
    m0 = float(root.find(f"{ns}network-processing-summary/{ns}standard-deviation/{ns}aposteriori").text)
    dof = int(root.find(f"{ns}network-processing-summary/{ns}project-equations/{ns}degrees-of-freedom").text)
    # measured on the shipped example: coordinates within 2e-7 mm, sigma0 equal to 8 digits
    assert max(diffs) < 1e-5
    assert dof == ours["dof"] and m0 == pytest.approx(ours["sigma0"], rel=1e-6)


@pytest.mark.parametrize("datum", ["fixed", "weighted", "station", "free-all"])
def test_every_datum_kind_reads_from_network_yaml(example, capsys, datum):
    rc, free = _json(capsys, ["adjust", str(example / "network.yaml"), "--json"])
    rows = ["name,x,y,z"] + [f"{n},{p['xyz'][0]!r},{p['xyz'][1]!r},{p['xyz'][2]!r}"
                             for n, p in free["points"].items() if n in ("P01", "P02", "P03", "P05")]
    (example / "nominals.csv").write_text("\n".join(rows) + "\n")
    new = {"fixed": "fixed: nominals.csv", "weighted": "weighted: {file: nominals.csv, sigma_mm: 0.01}",
           "station": "station: ST2", "free-all": "free: all"}[datum]
    _edit(example, "free: [P01, P02, P03, P04]", new)
    rc, out = _json(capsys, ["adjust", str(example / "network.yaml"), "--json"])
    assert rc == 0
    assert out["datum"]["kind"] == datum.split("-")[0]
    if datum == "fixed":
        assert out["points"]["P01"]["xyz"] == free["points"]["P01"]["xyz"]
        assert out["points"]["P01"]["sigma"] == [0, 0, 0]
    if datum == "station":
        assert out["stations"]["ST2"]["position"] == [0.0, 0.0, 0.0] and out["sigma0"] == pytest.approx(free["sigma0"])
    if datum == "free-all":
        assert len(out["datum"]["points"]) == 12


def test_a_level_reading_with_a_level_sigma_makes_a_level_observed_station(example, capsys):
    _edit(example, "{model: leica-at500}", "{model: leica-at500, sigma_level_arcsec: 1.0}")
    _edit(example, "    units: mm\n    levelled: true\n  ST4", "    units: mm\n    level: {up: [0, 0, 1]}\n  ST4")
    rc, out = _json(capsys, ["adjust", str(example / "network.yaml"), "--json"])
    assert rc == 0
    assert out["stations"]["ST3"]["kind"] == "level-observed" and out["stations"]["ST4"]["kind"] == "levelled"
    assert {o["kind"] for o in out["observations"] if o["station"] == "ST3"} >= {"level_x", "level_y"}
    assert out["instruments"]["ST1"]["sigma_level_arcsec"] == pytest.approx(1.0)
