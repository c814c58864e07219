"""`fieldcal import`: JSON contract, table, --csv (OWASP prefix), errors with exit 2."""

import json
import subprocess
import sys
from pathlib import Path

from fieldcal.cli import main

DATA = Path(__file__).parent / "data" / "io"
ROOT = Path(__file__).resolve().parent.parent


def test_json_contract(capsys):
    rc = main(["import", str(DATA / "sa_cartesian.txt"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["format"] == "sa" and out["units"] == "mm" and out["rounds"] == 2
    first = out["observations"][0]
    assert {k: first[k] for k in ("station", "round", "point", "x", "y", "z")} == {
        "station": "Frames::Station 1 (instrument)", "round": 1, "point": "ERS1",
        "x": -1200.5, "y": 300.25, "z": -45.125}
    assert first["source"]["line"] == 6 and len(first["source"]["sha256"]) == 64
    assert first["source"]["file"].endswith("sa_cartesian.txt")


def test_table_and_summary(capsys):
    rc = main(["import", str(DATA / "faro_features.txt")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "F1:2" in out and "12345.6789" in out and "faro_features.txt:3" in out
    assert "points 2  rounds 1  stations 2" in out and "FARO CAM2: header row matches" in out


def test_several_files_are_rounds(tmp_path, capsys):
    a, b = tmp_path / "r1.csv", tmp_path / "st.csv"
    a.write_text("name,x,y,z\nP1,1,2,3\nP2,4,5,6\n")
    b.write_text("name,x,y,z\nP1,1.1,2,3\nP2,4.1,5,6\n")
    rc = main(["import", str(a), str(b), "--units", "m", "--format", "csv", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    # stations default to the file name, so two files give two stations
    assert [o["round"] for o in out["observations"]] == [1, 1, 1, 1]
    b2 = tmp_path / "r1b.csv"
    b2.write_text("station,name,x,y,z\nST,P1,1.1,2,3\n")
    a.write_text("station,name,x,y,z\nST,P1,1,2,3\n")
    main(["import", str(a), str(b2), "--units", "mm", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert [o["round"] for o in out["observations"]] == [1, 2]


def test_csv_output_owasp_prefix(tmp_path, capsys):
    dest = tmp_path / "out.csv"
    rc = main(["import", str(DATA / "csv_rounds_formula_names.csv"), "--units", "mm", "--csv", str(dest)])
    assert rc == 0
    lines = dest.read_text().splitlines()
    assert lines[0] == "name,x,y,z,station,round"
    assert lines[1].startswith("'=SUM(A1),1.0,2.0,3.0") and lines[2].startswith("'+1,") and lines[4].startswith("'@x,")
    assert not list(tmp_path.glob(".fieldcal-*"))


def test_errors_exit_2_one_line(capsys):
    rc = main(["import", str(DATA / "no_units.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "does not state its units" in err and "--units mm|m|in" in err
    rc = main(["import", str(DATA / "ambiguous.txt"), "--units", "mm"])
    err = capsys.readouterr().err
    assert rc == 2 and "more than one format" in err and "--format sa|csv" in err
    rc = main(["import", str(DATA / "bad_cell_semicolon.txt"), "--format", "csv", "--units", "mm"])
    err = capsys.readouterr().err
    assert rc == 2 and "bad_cell_semicolon.txt:2:3: expected a number for 'y', found '12,3.4'" in err
    assert "Traceback" not in err
    rc = main(["import", "/nonexistent/file.txt"])
    assert rc == 2 and "file not found" in capsys.readouterr().err


def test_spherical_flags_and_profile(tmp_path, capsys):
    rc = main(["import", str(DATA / "spherical_deg_zenith.csv"), "--units", "mm", "--json"])
    assert rc == 2 and "--angles deg|gon|rad" in capsys.readouterr().err
    # the header 'V' does not say zenith or elevation: it must be stated
    rc = main(["import", str(DATA / "spherical_deg_zenith.csv"), "--units", "mm", "--angles", "deg",
               "--hz", "ccw", "--json"])
    err = capsys.readouterr().err
    assert rc == 2 and "the vertical angle column 'V' does not say whether it holds zenith angles" in err
    assert "--vertical zenith|elevation" in err
    rc = main(["import", str(DATA / "spherical_deg_zenith.csv"), "--units", "mm", "--angles", "deg",
               "--hz", "ccw", "--vertical", "zenith", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["format"] == "spherical" and len(out["observations"]) == 3


def test_spherical_vertical_only_from_unambiguous_headers(tmp_path, capsys):
    import math

    # elevations of +5..+20 deg under a 'Zenith' header: read as zenith angles (the header says
    # so) they put every point steeply above the tracker: a warning says so
    rows = "".join(f"P{i},{30 * i},{5 + 5 * i},{8000 + 100 * i}\n" for i in range(4))
    for header, stated, expect in (("Zenith", None, "zenith"), ("Elevation", None, "elevation"),
                                   ("El", None, "elevation"), ("Vertical angle", "elevation", "elevation")):
        f = tmp_path / f"{header.replace(' ', '_')}.csv"
        f.write_text(f"name,Hz,{header},D\n" + rows)
        args = ["import", str(f), "--units", "mm", "--angles", "deg", "--hz", "ccw", "--json"]
        rc = main(args + (["--vertical", stated] if stated else []))
        out = json.loads(capsys.readouterr().out)
        assert rc == 0 and f"vertical angle: {expect}" in out["reason"]
        z = out["observations"][1]["z"]
        d, v = 8100.0, math.radians(10.0)
        assert math.isclose(z, d * (math.cos(v) if expect == "zenith" else math.sin(v)), rel_tol=1e-12)
        assert any("within 45 deg of the vertical" in w for w in out["warnings"]) == (expect == "zenith")
    rc = main(["import", str(tmp_path / "Zenith.csv"), "--units", "mm", "--angles", "deg", "--hz", "ccw",
               "--vertical", "elevation"])
    assert rc == 2 and "holds zenith angles but elevation was stated" in capsys.readouterr().err


def test_help_does_not_import_numpy():
    code = ("import sys; from fieldcal.cli import main; rc = main(['import', '--help']); "
            "bad = [m for m in ('numpy', 'openpyxl', 'rich') if m in sys.modules]; "
            "sys.exit(1 if bad or rc else 0)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Example: fieldcal import exports/out-r1.txt --json" in proc.stdout


CAM2_HEAD = "Enabled,Feature,ID,x,y,z,i,j,k,Dev From Fit,Device Position,Probe,Device Name\r\n"


def test_faro_cam2_comma_separated_with_all_rounds_in_one_file(tmp_path, capsys):
    rows = []
    for r in range(3):   # the same Feature and ID again: the next round of the same point
        for k, p in enumerate(("ERS5", "ERS6", "ERS7", "ERS8")):
            rows.append(f"Checked,{p},1,{1000 * k + 0.01 * r},{200.5 + k},{300.25},  , , ,0.1,Device Position 1,"
                        "38.1,V200\r\n")
    f = tmp_path / "cam2.csv"
    f.write_text(CAM2_HEAD + "".join(rows))
    rc = main(["import", str(f), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["format"] == "faro" and "FARO CAM2" in out["reason"] and "comma-separated" in out["reason"]
    assert out["rounds"] == 3 and out["points"] == 4
    names = {o["point"] for o in out["observations"]}
    assert names == {"ERS5", "ERS6", "ERS7", "ERS8"}          # not renamed ERS6:1
    # one feature with several IDs still names its points FEATURE:ID
    f2 = tmp_path / "cam2-multi.csv"
    f2.write_text(CAM2_HEAD + "".join(f"Checked,M1,{i},{i}.5,2,3, , , ,0,Device Position 1,38.1,V\r\n"
                                      for i in (1, 2, 3)))
    rc = main(["import", str(f2), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and [o["point"] for o in out["observations"]] == ["M1:1", "M1:2", "M1:3"]


def test_vstars_states_its_mm_assumption(tmp_path, capsys):
    rc = main(["import", str(DATA / "vstars_bundle.csv"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and "units not stated in the file: mm assumed" in out["reason"]
    rc = main(["import", str(DATA / "vstars_bundle.csv"), "--units", "mm", "--json"])
    assert "assumed" not in json.loads(capsys.readouterr().out)["reason"]
    from fieldcal.campaign.batch_operator import store_import
    from fieldcal.io import read_export
    from fieldcal.io.sniff import VSTARS_STORE_UNITS
    from fieldcal.store import Store

    raw = (DATA / "vstars_bundle.csv").read_bytes()
    with Store.open(tmp_path / "fieldcal.db", create=True) as st:
        store_import(st, "vstars_bundle.csv", raw, read_export(str(DATA / "vstars_bundle.csv")), "p", "S", {}, "t")
        assert st.imports()[0].units == VSTARS_STORE_UNITS
