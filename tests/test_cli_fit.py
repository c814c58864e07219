import json

import numpy as np
import pytest

from fieldcal.cli import main
from fieldcal.core.transforms import Transform

NOMINAL = {"ERS1": (2021.43, -1560.37, 3483.62), "ERS2": (1771.01, 1498.50, 3498.39),
           "ERS3": (5348.94, 1849.68, 3587.31), "ERS4": (5445.20, -1574.49, 3545.40)}


def write(path, rows, header=None):
    body = [f"{n},{float(x)!r},{float(y)!r},{float(z)!r}" for n, (x, y, z) in rows.items()]
    lines = ([header] if header else []) + body
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return str(path)


@pytest.fixture
def pair(tmp_path):
    T = Transform.from_euler("ZXY", [0.6, 0.001, 0.002], [-3000.0, 1200.0, -900.0])
    rng = np.random.default_rng(0)
    measured = {n: tuple(T.inverse().apply(np.array(p)) + rng.normal(scale=0.01, size=3)) for n, p in NOMINAL.items()}
    measured["EXTRA"] = (1.0, 2.0, 3.0)
    return write(tmp_path / "nominal.csv", NOMINAL, "name,x,y,z"), write(tmp_path / "measured.csv", measured), T


def test_fit_json_contract(pair, capsys):
    nom, meas, T = pair
    rc = main(["fit", nom, meas, "--json", "--rms-tol", "0.05"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert set(out) >= {"rotation", "translation", "scale", "rms", "max", "dof", "outcome", "residuals"}
    assert np.allclose(out["rotation"], T.R, atol=1e-5)
    assert np.allclose(out["translation"], T.t, atol=0.1)
    assert out["scale"] == 1.0 and out["outcome"] == "pass" and out["dof"] == 6
    assert set(out["residuals"]) == set(NOMINAL)
    assert set(out["residuals"]["ERS1"]) == {"dx", "dy", "dz", "d", "used"}
    assert out["unmatched"]["measured"] == ["EXTRA"]


def test_fit_human_table_and_fail_exit_code(pair, capsys):
    nom, meas, _ = pair
    rc = main(["fit", nom, meas, "--max-tol", "0.00001", "--exclude", "ERS4"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "FAIL" in out and "excluded" in out and "ERS4" in out and "EXTRA" in out


def test_fit_with_level_and_dof(pair, capsys):
    nom, meas, _ = pair
    rc = main(["fit", nom, meas, "--up", "0,0,1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["free"] == ["tx", "ty", "tz", "rz"]
    rc = main(["fit", nom, meas, "--dof", "tx,ty,tz,rx,ry,rz,s", "--json"])
    assert json.loads(capsys.readouterr().out)["dof"] == 12 - 7


@pytest.mark.parametrize(
    "content,expect",
    [
        ("", "no points"),
        ("ERS1,1,2,3\n", "at least 3"),
        ("A,0,0,0\nB,1000,0,0\nC,2000,0,0\n", "collinear"),
        ("X1,0,0,0\nX2,1000,0,0\nX3,0,1000,0\n", "in common"),
        ("ERS1,1,2,3\nERS2,4,abc,6\n", ":2:3: expected a number for 'y', found 'abc'"),
        ("ERS1,1,2\n", ":1: expected 4 columns"),
    ],
)
def test_bad_input_exit_2_one_line(tmp_path, capsys, content, expect):
    nom = write(tmp_path / "nominal.csv", NOMINAL)
    if expect == "collinear":
        nom = write(tmp_path / "nominal.csv", {"A": (0, 0, 0), "B": (1000, 0, 0), "C": (2000, 0, 0)})
    bad = tmp_path / "bad.csv"
    bad.write_text(content)
    rc = main(["fit", nom, str(bad)])
    err = capsys.readouterr().err
    assert rc == 2
    assert expect in err
    assert "Traceback" not in err
    assert err.startswith("error: ")
    if ":" in expect[:3]:
        assert str(bad) in err  # names the file and row


def test_missing_file(capsys):
    rc = main(["fit", "/nonexistent/a.csv", "/nonexistent/b.csv"])
    assert rc == 2 and "file not found" in capsys.readouterr().err


def test_bad_option_values(pair, capsys):
    nom, meas, _ = pair
    assert main(["fit", nom, meas, "--up", "0,0"]) == 2
    assert "--up expects 3" in capsys.readouterr().err
    assert main(["fit", nom, meas, "--dof", "tx,qq"]) == 2
    assert "unknown degrees of freedom: qq" in capsys.readouterr().err
