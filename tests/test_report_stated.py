"""The report's stated uncertainty and risk (docs/report.md, docs/uncertainty.md): sigma and U
(k = 2) per point on every field sheet, En and the method agreement on Consistency, the decision
rule and false-fail risks on the Summary, and the Network adjustment sheet, checked by the cell
values read back from the file against what the run itself states (``run --json``)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from openpyxl import load_workbook
from scipy.stats import chi2
from test_network_recipe import _campaign as network_campaign

from fieldcal.app.campaigns import published_uncertainty
from fieldcal.cli import main
from fieldcal.report.writer import render_to


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    from fieldcal.app.demo import run_demo

    folder, report, _ = run_demo(tmp_path_factory.mktemp("stated") / "demo", 11)
    (folder / "risk.json").write_text(json.dumps(report.risk))
    return folder


@pytest.fixture(scope="module")
def book(demo, tmp_path_factory):
    _, path = render_to(demo, tmp_path_factory.mktemp("out") / "r.xlsx")
    return load_workbook(path)


def table(ws, first: str):
    """(header row, the rows below it up to the first empty row) of the table whose header
    starts with ``first`` and has more than one cell."""
    rows = list(ws.iter_rows())
    for i, r in enumerate(rows):
        vals = [c.value for c in r]
        if vals and vals[0] == first and sum(v is not None for v in vals) > 2:
            body = []
            for rr in rows[i + 1:]:
                if rr[0].value is None:
                    break
                body.append(rr)
            return [v for v in vals if v is not None], body
    raise AssertionError(f"no table headed {first!r} on {ws.title}")


def kv(ws, label: str):
    for r in ws.iter_rows(values_only=True):
        if r and r[0] == label:
            return r[1]
    raise AssertionError(f"no {label!r} on the sheet")


def test_every_field_sheet_states_sigma_and_U_per_point(demo, book):
    unc = published_uncertainty(demo)  # what run --json states as "uncertainty"
    sheets = {"external": "External field", "inner/multipoint": "Inner multipoint",
              "inner/two-point-level": "Inner two-point-level", "inner/two-station": "Inner two-station"}
    assert set(unc) == set(sheets)
    for field, title in sheets.items():
        head, body = table(book[title], "Point")
        head, body = (head, body) if "sigma x" in head else table_after(book[title], "sigma x")
        assert head == ["Point", "sigma x", "sigma y", "sigma z", "U x (k=2)", "U y (k=2)", "U z (k=2)"]
        assert [r[0].value for r in body] == list(unc[field])
        for r in body:
            sigma = unc[field][r[0].value]["sigma"]
            got = [c.value for c in r[1:7]]
            assert all(isinstance(v, float) for v in got)
            assert got[:3] == pytest.approx(sigma, rel=1e-12)
            assert got[3:] == pytest.approx([2 * s for s in sigma], rel=1e-12)
            assert all('" mm"' in c.number_format for c in r[1:7])
            assert 0.001 < max(sigma) < 0.1  # an AT901-class tracker over a hall: tens of um


def table_after(ws, col2: str):
    rows = list(ws.iter_rows())
    for i, r in enumerate(rows):
        if len(r) > 1 and r[0].value == "Point" and r[1].value == col2:
            body = []
            for rr in rows[i + 1:]:
                if rr[0].value is None:
                    break
                body.append(rr)
            return [c.value for c in r if c.value is not None], body
    raise AssertionError(f"no sigma table on {ws.title}")


def test_consistency_sheet_shows_En_and_the_method_agreement(demo, book):
    from fieldcal.report.data import gather

    step = next(s for s in gather(demo).steps if s.kind == "consistency")
    ws = book["Consistency"]
    head, body = table(ws, "Method")
    while "En x" not in head:  # tables 6 and 7 come first
        rows = list(ws.iter_rows())
        at = next(i for i, r in enumerate(rows) if r[0].value == "Method" and r[2].value == "En x")
        head = [c.value for c in rows[at] if c.value is not None]
        body = []
        for rr in rows[at + 1:]:
            if rr[0].value is None:
                break
            body.append(rr)
    n = 0
    for r in body:
        m, p = r[0].value, r[1].value
        v = step.result["methods"][m]["points"][p]
        assert [c.value for c in r[2:5]] == pytest.approx(v["En"], rel=1e-12)
        assert [c.value for c in r[5:8]] == pytest.approx(v["u_in"], rel=1e-12)
        bad = [ax for ax, e in zip("xyz", v["En"]) if e > 1]
        assert r[8].value == (f"EN > 1 ({', '.join(bad)})" if bad else "pass")
        n += 1
    assert n == sum(len(mv["points"]) for mv in step.result["methods"].values()) == 12
    head, body = table(ws, "Pair")
    assert head[:5] == ["Pair", "d2", "Degrees of freedom", "Limit", "False-fail"]
    agreement = step.result["method_agreement"]
    assert [r[0].value for r in body] == list(agreement)
    for r in body:
        j = agreement[r[0].value]["joint"]
        vals = [c.value for c in r if c.value is not None]
        assert vals[1:5] == pytest.approx([j["d2"], j["dof"], chi2.ppf(0.99, j["dof"]), 0.01], rel=1e-9)


def test_summary_states_the_rule_and_the_risk_of_each_tolerance(demo, book):
    risk = json.loads((demo / "risk.json").read_text())  # as the run printed it (--json "risk")
    ws = book["Summary"]
    assert kv(ws, "Decision rule").startswith("simple (ISO 14253-1")
    assert kv(ws, "Campaign false-fail risk") == pytest.approx(risk["campaign_false_fail"], rel=1e-12)
    _, body = table(ws, "Tolerance (procedure:step[:method])")
    got = {r[0].value: [c.value for c in r if c.value is not None] for r in body}
    assert set(got) == set(risk["tolerances"])
    for key, v in risk["tolerances"].items():
        assert got[key][-1] == pytest.approx(v["false_fail"], abs=0)
        assert got[key][-2] == ("auto" if v["auto"] else "recipe")


def test_unknown_instrument_says_not_stated(demo, tmp_path):
    folder = tmp_path / "unknown"
    shutil.copytree(demo, folder)
    cy = folder / "campaign.yaml"
    lines = cy.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("instrument:"))
    lines[i] = "instrument: {model: Tracker-X, serial: '1'}"
    while i + 1 < len(lines) and lines[i + 1].startswith(" "):
        del lines[i + 1]
    lines = [ln.replace("round_tol_mm: auto", "round_tol_mm: 0.1") for ln in lines]  # auto needs a model
    cy.write_text("\n".join(lines) + "\n")
    from fieldcal.app.campaigns import run

    run(folder)
    _, path = render_to(folder, tmp_path / "u.xlsx")
    ws = load_workbook(path)["External field"]
    assert kv(ws, "Uncertainty") == "not stated: instrument model unknown (Tracker-X)"


@pytest.fixture(scope="module")
def network(tmp_path_factory):
    folder, _ = network_campaign(tmp_path_factory.mktemp("netrep"), blunder_mm=2.0)
    assert main(["run", str(folder)]) == 0
    return folder


def test_network_sheet(network, tmp_path):
    from fieldcal.store import Store

    with Store.open(network / "fieldcal.db") as st:
        prov = st.field_provenance("network")
    _, path = render_to(network, tmp_path / "n.xlsx")
    wb = load_workbook(path)
    assert "Network adjustment" in wb.sheetnames
    ws = wb["Network adjustment"]
    assert kv(ws, "sigma0 (a posteriori)") == pytest.approx(prov["sigma0"], rel=1e-12)
    assert kv(ws, "Redundancy (dof)") == prov["dof"]
    assert kv(ws, "Datum").endswith("P01, P02, P03, P04")
    _, body = table(ws, "Station")
    assert [r[0].value for r in body] == ["ST1", "ST2", "ST3"]
    head, body = table(ws, "Point")
    assert head[-3:] == ["a (95 %)", "b (95 %)", "c (95 %)"]
    k95 = chi2.ppf(0.95, 3)
    for r in body:
        cov = np.array(prov["covariance_mm2"][r[0].value])  # independent: eigenvalues of the stored cov
        axes = np.sqrt(k95 * np.sort(np.linalg.eigvalsh(cov))[::-1])
        assert [c.value for c in r[7:10]] == pytest.approx(axes.tolist(), rel=1e-6)
        assert [c.value for c in r[4:7]] == pytest.approx(np.sqrt(np.diag(cov)).tolist(), rel=1e-12)
    rows = [[c for c in r if c is not None] for r in ws.iter_rows(values_only=True)]
    outlier = next(r for r in rows if r[:3] == ["ST2", "P04", "d"])
    assert outlier[3] > 10 and outlier[5] == "removed, adjusted again"  # the 2 mm blunder, named
    # known truth: +2 mm on x of that shot changes its distance by 2 x / |xyz| (mm)
    x, y, z = (float(v) for v in (network / "exports" / "st2.csv").read_text().splitlines()[4].split(",")[1:])
    assert outlier[4] == pytest.approx(2.0 * x / np.sqrt(x * x + y * y + z * z), abs=0.005)
    charts = ws._charts
    assert len(charts) == 4 and all(type(c).__name__ == "ScatterChart" for c in charts)
    titles = ["".join(r.t for p in c.title.tx.rich.p for r in (p.r or [])) for c in charts]
    assert titles == ["Angle residuals against range", "Distance residuals against range",
                      "Angle residuals against zenith angle V", "Distance residuals against zenith angle V"]
    data = next(i for i, r in enumerate(rows) if r[:3] == ["Station", "Point", "Range"])
    n_shots = sum(1 for r in rows[data + 1:] if len(r) == 7 and isinstance(r[2], float))
    assert n_shots == 8 * 3 - 1  # 8 points from 3 stations, the blunder's shot removed


def test_network_sheet_prints_legibly_with_its_charts(network, tmp_path):
    import statistics

    from test_report_print import pages_of, to_pdf

    data, xlsx = render_to(network, tmp_path / "n.xlsx")
    pages = pages_of(to_pdf(xlsx, tmp_path))
    net = [i for i, p in enumerate(pages) if "adjustment" in " ".join(w for _, w in p[:12])]
    assert len(net) >= 3  # summary and tables, then the charts (two a page)
    for i, words in enumerate(pages, start=1):
        text = " ".join(w for _, w in words)
        assert statistics.median(h for h, _ in words) >= 8.0, f"page {i}"
        assert "###" not in text and f"Page {i} of {len(pages)}" in text and data.report_id in text
    text = " ".join(w for i in net for _, w in pages[i])
    for s in ("sigma0", "a (95 %)", "removed, adjusted again", "Angle residuals against range",
              "Distance residuals against zenith angle V"):
        assert s in text, s


def test_summary_shows_the_level_against_the_fields_vertical(tmp_path):
    from campaign_helpers import make_campaign
    from test_consistency_uncertainty import method_one_site

    from fieldcal.app.campaigns import run

    # 10 arcsec off level at the outside station, which says levelled: true (caught inside)
    folder = make_campaign(tmp_path, method_one_site(out_tilt_deg=10 / 3600), "bad")
    lc = run(folder).details["inner-field-multipoint"]["locate-in"]["level_check"]
    _, path = render_to(folder, tmp_path / "l.xlsx")
    ws = load_workbook(path)["Summary"]
    head, body = table(ws, "Step")
    assert head == ["Step", "Station", "Field", "Angle", "u (k = 1)", "Limit", "Outcome"]
    row = next([c for c in r if c.value is not None] for r in body
               if r[0].value == "inner-field-multipoint:locate-in")
    assert [c.value for c in row[1:7]] == ["IN", "external", pytest.approx(lc["angle_arcsec"]),
                                          pytest.approx(lc["u_arcsec"]), pytest.approx(lc["limit_arcsec"]), "FAIL"]
    assert row[3].value == pytest.approx(10.0, abs=4 * lc["u_arcsec"]) and '" arcsec"' in row[3].number_format
