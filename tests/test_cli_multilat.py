"""CLI: selfcal, multilaterate, layout compare/optimize (docs/methods.md §8)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import typer

from fieldcal.cli import multilat
from fieldcal.errors import FieldcalError

ROOT = Path(__file__).resolve().parents[1]
S3 = np.sqrt(3)


def _fallback_main(argv):
    """Stand-in for fieldcal.cli.main while other command modules are in progress."""
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.callback()(lambda: None)
    multilat.register(app)
    try:
        app(args=argv, prog_name="fieldcal", standalone_mode=False)
    except FieldcalError as exc:
        sys.stderr.write(f"error: {exc.one_line()}\n")
        return exc.exit_code
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except Exception as exc:  # click usage errors
        if hasattr(exc, "show"):
            exc.show()
            return 2
        raise
    return 0


try:
    from fieldcal.cli import main as _main
except Exception:  # noqa: BLE001 - the app may not assemble yet
    _main = _fallback_main


@pytest.fixture
def run(capsys, monkeypatch):
    monkeypatch.setenv("NO_COLOR", "1")
    monkeypatch.setenv("COLUMNS", "100")

    def go(*args):
        rc = _main([str(a) for a in args])
        out, err = capsys.readouterr()
        return rc, out, err
    return go


def tetra_csv(tmp_path, extra="", header=True):
    e = 5000.0
    x = np.array([[0, 0, 0], [e, 0, 0], [e / 2, e * S3 / 2, 0], [e / 2, e * S3 / 6, e * np.sqrt(2 / 3)]])
    lines = ["\ufeff# regular tetrahedron, edge 5 m", ""]
    if header:
        lines.append("from,to,distance,sigma")
    for b in range(4):
        for a in range(b + 1, 4):
            lines.append(f"M{b + 1},M{a + 1},{np.linalg.norm(x[a] - x[b]):.6f},0.01")
    p = tmp_path / "d.csv"
    p.write_text("\n".join(lines) + "\n" + extra, encoding="utf-8")
    return p, x


def test_selfcal_json(run, tmp_path):
    p, x = tetra_csv(tmp_path)
    rc, out, err = run("selfcal", p, "--mc", 20000, "--seed", 1, "--json")
    assert rc == 0, err
    doc = json.loads(out)
    assert np.allclose(doc["stations"]["M4"], x[3], atol=1e-5)
    assert set(doc["sigma"]) == {"sequential", "rigorous", "monte_carlo"}
    assert "M1" not in doc["sigma"]["rigorous"]
    assert doc["variance_sum"]["sequential"] == pytest.approx(16.375e-4, rel=1e-5)
    assert doc["variance_sum"]["rigorous"] == pytest.approx(28 / 3 * 1e-4, rel=1e-5)
    assert doc["inner_constraint_trace"] == pytest.approx(3.75e-4, rel=1e-5)
    assert set(doc["residuals"]) == {"M1-M2", "M1-M3", "M2-M3", "M1-M4", "M2-M4", "M3-M4"}
    assert any("disagree" in w for w in doc["warnings"])
    assert doc["monte_carlo_info"]["seed"] == 1
    # 4 stations, 6 distances: as many distances as unknowns, the residual test cannot fail
    assert doc["dof"] == 0
    assert any(w.startswith("no redundancy: the residuals cannot test the distances") for w in doc["warnings"])


def test_selfcal_human_output_labels_propagation(run, tmp_path):
    p, _ = tetra_csv(tmp_path, header=False)
    rc, out, _ = run("selfcal", p)
    assert rc == 0
    assert "sequential (paper eq. 5" in out and "rigorous (first order" in out
    assert "NOTE: sequential and rigorous propagation disagree" in out


def test_selfcal_repeats_and_rigorous_only(run, tmp_path):
    p, _ = tetra_csv(tmp_path, extra="M1,M2,5000.004,0.01\n")
    rc, out, _ = run("selfcal", p, "--propagation", "rigorous", "--json", "--free-network")
    doc = json.loads(out)
    assert rc == 0 and set(doc["sigma"]) == {"rigorous"}
    assert "M1-M2#2" in doc["residuals"] and doc["dof"] == 1
    assert doc["free_network"]["trace"] == pytest.approx(doc["inner_constraint_trace"])


def test_selfcal_five_stations_no_sequential(run, tmp_path):
    rng = np.random.default_rng(0)
    x = np.vstack([[0, 0, 0], [6000, 0, 0], [1000, 5000, 0], [2000, 2000, 4000], [5000, 4000, 3000]])
    rows = ["from,to,distance"]
    for b in range(5):
        for a in range(b + 1, 5):
            rows.append(f"M{b + 1},M{a + 1},{np.linalg.norm(x[a] - x[b]) + rng.normal(0, 0.01):.5f}")
    p = tmp_path / "five.csv"
    p.write_text("\n".join(rows))
    rc, out, _ = run("selfcal", p, "--json", "--sigma-d", 0.01)
    doc = json.loads(out)
    assert rc == 0 and "sequential" not in doc["sigma"] and doc["dof"] == 1
    rc, _, err = run("selfcal", p, "--propagation", "sequential")
    assert rc == 2 and "4-station" in err


def test_selfcal_bad_cell_names_file_line_col(run, tmp_path):
    p, _ = tetra_csv(tmp_path, extra="M1,M3,abc,0.01\n")
    rc, out, err = run("selfcal", p, "--json")
    assert rc == 2 and out == ""
    assert f"{p}:10:3" in err and "expected a number" in err  # line 10, cell 3


def test_selfcal_coplanar_names_stations(run, tmp_path):
    p = tmp_path / "flat.csv"
    x = np.array([[0, 0, 0], [5000, 0, 0], [0, 4000, 0], [3000, 3000, 0.0]])
    p.write_text("\n".join(f"M{b + 1},M{a + 1},{np.linalg.norm(x[a] - x[b])}"
                           for b in range(4) for a in range(b + 1, 4)))
    rc, _, err = run("selfcal", p)
    assert rc == 2 and "M1, M2, M3, M4 are coplanar" in err and str(p) in err


def test_selfcal_missing_file(run, tmp_path):
    rc, _, err = run("selfcal", tmp_path / "nope.csv")
    assert rc == 2 and "not found" in err


def test_multilaterate_wolf(run, tmp_path):
    # Wolf (1979) via Krumm 2020 / GNU Gama (oracles/multilateration.json), in m in the files
    st = tmp_path / "st.csv"
    st.write_text("name,x_m,y_m,z_m\n1,1200,900,900\n2,900,600,900\n3,600,900,900\n4,900,1200,900\n")
    d = tmp_path / "d.csv"
    d.write_text("target;station;distance_m;sigma_mm\nP;1;499.99;10\nP;2;500.00;10\nP;3;500.01;10\nP;4;500.02;10\n")
    rc, out, err = run("multilaterate", st, d, "--json")
    assert rc == 0, err
    p = json.loads(out)["targets"]["P"]
    assert np.allclose(p["position"], [900016.667, 899983.3333333, 1300006.249413], atol=1e-5)
    assert np.allclose(p["sigma"], [11.785, 11.785, 6.25], atol=5e-4)
    assert p["dof"] == 1 and p["s0"] == pytest.approx(1.0, abs=1e-6)


def test_multilaterate_with_selfcal_covariance(run, tmp_path):
    p, x = tetra_csv(tmp_path)
    rc, out, _ = run("selfcal", p, "--json")
    sj = tmp_path / "sc.json"
    sj.write_text(out)
    t = np.array([2000.0, 1500.0, 1200.0])
    td = tmp_path / "t.csv"
    td.write_text("station,distance\n" + "".join(f"M{k + 1},{np.linalg.norm(x[k] - t):.6f}\n" for k in range(4)))
    rc, out, err = run("multilaterate", sj, td, "--json")
    assert rc == 0, err
    doc = json.loads(out)
    tg = doc["targets"]["T"]
    assert np.allclose(tg["position"], t, atol=1e-4)
    assert max(tg["sigma_stations"]) > 0 and doc["covariance_from"] == "distances and stations"


def test_multilaterate_unknown_station(run, tmp_path):
    st = tmp_path / "st.csv"
    st.write_text("M1,0,0,0\nM2,1,0,0\nM3,0,1,0\n")
    d = tmp_path / "d.csv"
    d.write_text("M9,5\n")
    rc, _, err = run("multilaterate", st, d)
    assert rc == 2 and f"{d}:1" in err and "M9" in err


def test_layout_compare_json(run):
    rc, out, err = run("layout", "compare", "--layout", "tri-rectangular", "--layout", "general",
                       "--mc", 5000, "--seed", 4, "--json")
    assert rc == 0, err
    doc = json.loads(out)
    names = [lay["name"] for lay in doc["layouts"]]
    assert names == ["tri-rectangular", "general"]
    tri = doc["layouts"][0]
    assert tri["designed"]["y3"] == pytest.approx(3700) and tri["designed"]["z4"] == pytest.approx(3000)
    assert len(tri["experiments"]) == 3 and set(tri["sigma"]) == {"sequential", "rigorous", "monte_carlo"}
    assert all("wins" in v["statement"] for v in doc["verdicts"])
    assert any("5500" in n for n in doc["notes"])


def test_layout_compare_template_file(run):
    rc, out, err = run("layout", "compare", "--layout", ROOT / "templates" / "layout.yaml",
                       "--mc", 2000, "--seed", 1)
    assert rc == 0, err
    assert "tri-rectangular-6m" in out and "Which layout wins" in out


def test_layout_compare_bad_layout(run):
    rc, _, err = run("layout", "compare", "--layout", "pyramid")
    assert rc == 2 and "pyramid" in err


def test_layout_optimize_json(run):
    rc, out, err = run("layout", "optimize", "--criterion", "inner-trace", "--starts", 2,
                       "--seed", 0, "--json")
    assert rc == 0, err
    doc = json.loads(out)
    assert doc["value"] == pytest.approx(3.75e-4, rel=1e-4)
    assert set(doc["standard_layouts"]) == {"tri-rectangular", "regular-tetrahedron", "general"}
    rc, _, err = run("layout", "optimize", "--criterion", "volume", "--volume", "1,2,3")
    assert rc == 2 and "six numbers" in err


def test_docstrings_end_with_example():
    for fn in (multilat.selfcal, multilat.multilaterate, multilat.layout_compare, multilat.layout_optimize):
        assert fn.__doc__.strip().splitlines()[-1].strip().startswith("Example: fieldcal ")


def test_module_does_not_import_numpy():
    code = "import sys, fieldcal.cli.multilat; print('numpy' in sys.modules, 'rich' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_core_does_not_import_cli_libraries():
    code = ("import sys; import fieldcal.core.selfcal, fieldcal.core.propagation, fieldcal.core.layout, "
            "fieldcal.core.layout_optimize, fieldcal.core.multilateration; "
            "print(any(m in sys.modules for m in ('typer', 'rich', 'yaml', 'openpyxl')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "False"


def test_distances_from_xlsx_and_decimal_comma(tmp_path, capsys):
    """DISTANCES may be any importable table: an .xlsx sheet or ';' with a decimal comma."""
    import itertools
    import json as _json

    import numpy as _np
    from openpyxl import Workbook

    from fieldcal.cli import main as _main

    P = {"M1": [0, 0, 0], "M2": [5000, 0, 0], "M3": [2500, 4330.127, 0], "M4": [2500, 1443.376, 4082.483]}
    wb = Workbook()
    ws = wb.active
    ws.append(["from", "to", "distance", "sigma"])
    lines = ["from;to;distance;sigma"]
    for a, b in itertools.combinations(P, 2):
        d = float(_np.linalg.norm(_np.subtract(P[a], P[b])))
        ws.append([a, b, d, 0.01])
        lines.append(f"{a};{b};{d:.6f};0.01".replace(".", ","))
    wb.save(tmp_path / "d.xlsx")
    (tmp_path / "d.csv").write_text("\n".join(lines) + "\n")
    outs = []
    for f in ("d.xlsx", "d.csv"):
        assert _main(["selfcal", str(tmp_path / f), "--json"]) == 0
        outs.append(_json.loads(capsys.readouterr().out)["stations"])
    for a, b in zip(outs[0].values(), outs[1].values()):
        assert _np.allclose(a, b, atol=1e-5)
    assert outs[0]["M2"][0] == pytest.approx(5000.0, abs=1e-6)
