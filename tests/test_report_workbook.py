"""The report workbook: sheets, numeric cells, text cells, determinism, template, LibreOffice."""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest
from openpyxl import load_workbook

from fieldcal.errors import InputError
from fieldcal.report.contents import content_digest, read_cells
from fieldcal.report.writer import render_to, write_report

SHEETS = ["Summary", "External field", "Inner multipoint", "Inner two-point-level",
          "Inner two-station", "Consistency", "Fits", "Imports", "Observations", "Audit",
          "Signature"]
EVIL = '=HYPERLINK("http://evil.example/x","click")'


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from fieldcal.app.demo import run_demo

    folder, report, _ = run_demo(tmp_path_factory.mktemp("rep") / "demo", 6)
    (folder / "outcome.txt").write_text(report.outcome)
    return folder


@pytest.fixture(scope="module")
def evil(demo, tmp_path_factory):
    """The demo plus one import whose point name and source text look like formulas."""
    from fieldcal.store import Store

    folder = tmp_path_factory.mktemp("evil") / "c"
    shutil.copytree(demo, folder)
    with Store.open(folder / "fieldcal.db") as st:
        sha = st.add_raw_file("=cmd|' /C calc'!A0.txt", b"evil\n")
        st.add_import("extra", "X", None, sha, "delimited", "mm", [
            {"point": EVIL, "round": 1, "x": 1.0, "y": 2.0, "z": 3.0, "line": 1,
             "text": "@SUM(1+1)\x01\x07 tab\there"}])
    return folder


@pytest.fixture(scope="module")
def report(demo, tmp_path_factory):
    _, path = render_to(demo, tmp_path_factory.mktemp("out") / "r.xlsx")
    return path


def rows(path, sheet):
    return read_cells(path)[sheet]


def find(table, label):
    for r in table:
        if r and r[0] == label:
            return r
    raise AssertionError(f"no row {label!r}")


def test_sheets_in_order_signature_last_with_end_marker(report):
    cells = read_cells(report)
    assert list(cells) == SHEETS
    sig = cells["Signature"]
    rid = find(sig, "Report id")[1]
    assert rid.startswith("FC-") and len(rid) == 19
    assert [r for r in sig if r and r[0]][-1][0] == f"END OF REPORT {rid}"
    assert any(r and r[0] == "none: this report was written unsigned" for r in sig)


def test_summary_names_everything(report, demo):
    from fieldcal import __version__

    s = rows(report, "Summary")
    assert find(s, "Campaign")[1] == "DEMO-SEED-HALL"
    assert find(s, "Operator")[1] == "Demo Operator"
    assert find(s, "Software")[1] == f"fieldcal {__version__}"
    assert find(s, "Overall verdict")[1] == (demo / "outcome.txt").read_text().upper()
    procs = [r for r in s if r and r[0] in ("external-field", "consistency-check") and r[1] == 1]
    assert len(procs) == 2 and all(len(r[5]) == 64 for r in procs)
    # every pass/fail row names its tolerance and decision rule (the decision-rule table)
    from fieldcal.store import Store

    with Store.open(demo / "fieldcal.db") as st:  # the demo's outer round tolerance is auto
        tol = st.latest_step("external-field", "average-out").result["round_tol"]
    avg = [r for r in s if len(r) > 6 and r[1] == "average-out" and r[0] == "external-field"]
    assert avg[-1][2] == tol and f"<= {tol:g} mm passes" in avg[-1][5]
    cons = [r for r in s if len(r) > 6 and r[1] == "consistency" and r[0] == "consistency-check"]
    assert (cons[-1][2], cons[-1][3]) == (0.1, 0.15) and "mean inside - mean outside" in cons[-1][5]


def test_numbers_are_numeric_with_mm_formats(report, demo):
    from fieldcal.store import Store

    wb = load_workbook(report)
    ws = wb["External field"]
    hdr = next(r for r in ws.iter_rows() if r[0].value == "Point")[0].row
    ers1 = ws.cell(row=hdr + 1, column=1)
    assert ers1.value == "ERS1"
    x, dev = ws.cell(row=hdr + 1, column=2), ws.cell(row=hdr + 1, column=5)
    assert x.data_type == "n" and "mm" in x.number_format and "mm" in dev.number_format
    with Store.open(demo / "fieldcal.db") as st:
        # full precision, not rounded text (openpyxl writes 16 significant digits)
            assert x.value == pytest.approx(st.field("external")["ERS1"][0], rel=1e-15, abs=0)
    obs = wb["Observations"]
    assert obs.cell(row=4, column=7).data_type == "n"


def test_text_from_files_stays_text(evil, tmp_path):
    _, path = render_to(evil, tmp_path / "e.xlsx")
    with zipfile.ZipFile(path) as zf:
        xml = b"".join(zf.read(n) for n in zf.namelist() if n.startswith("xl/worksheets/"))
    assert b"<f>" not in xml and b"<f " not in xml
    wb = load_workbook(path)
    cells = [c for sheet in ("Observations", "Imports") for row in wb[sheet].iter_rows()
             for c in row
             if isinstance(c.value, str) and c.value.startswith(("=HYP", "=cmd", "@SUM"))]
    assert {c.value for c in cells} >= {EVIL, "=cmd|' /C calc'!A0.txt"}
    assert all(c.data_type == "s" for c in cells)
    text = next(c.value for c in cells if c.value.startswith("@SUM"))
    assert text == "@SUM(1+1)\\x01\\x07 tab\there"


def test_same_campaign_same_content(demo, tmp_path):
    a = write_report(demo, tmp_path / "a.xlsx")   # writing records an audit event ...
    b = write_report(demo, tmp_path / "b.xlsx")   # ... which the next render leaves out
    assert a.report_id == b.report_id
    assert read_cells(a.path) == read_cells(b.path)
    assert a.content_sha256 == b.content_sha256 == content_digest(b.path).sha256
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file left


def test_report_events_are_audited(demo, tmp_path):
    from fieldcal.store import Store

    res = write_report(demo, tmp_path / "c.xlsx")
    with Store.open(demo / "fieldcal.db") as st:
        e = st.audit_entries()[-1]
        assert st.verify() == []
    assert e.action == "report_written" and e.detail["report_id"] == res.report_id
    assert e.detail["sha256"] == res.sha256


def test_amended_report_names_the_old_one(demo, tmp_path):
    old = write_report(demo, tmp_path / "old.xlsx")
    with pytest.raises(InputError, match="reason"):
        write_report(demo, tmp_path / "x.xlsx", supersedes=old.report_id)
    new = write_report(demo, tmp_path / "new.xlsx", supersedes=old.report_id,
                       reason="typo in the cover fields")
    assert new.report_id != old.report_id
    sig = rows(new.path, "Signature")
    assert find(sig, "Supersedes")[1] == old.report_id
    assert find(sig, "Reason")[1] == "typo in the cover fields"


def test_consistency_tables_and_chart(report):
    c = rows(report, "Consistency")
    t7 = next(i for i, r in enumerate(c) if r and str(r[0]).startswith("Table 7"))
    hdr = c[t7 + 1]
    assert hdr[:8] == ["Method", "Point", "mean dX", "mean dY", "mean dZ", "max mutual dX",
                       "max mutual dY", "max mutual dZ"]
    first = c[t7 + 2]
    assert first[0] == "multipoint" and first[1] == "P1"
    assert all(isinstance(v, float) for v in first[2:8]) and first[5] >= abs(first[2])
    assert first[8].startswith(("pass", "FAIL"))
    with zipfile.ZipFile(report) as zf:
        charts = [n for n in zf.namelist() if n.startswith("xl/charts/chart")]
    assert len(charts) == 2


def test_fits_sheet_has_dof_residuals_and_containment(report):
    f = rows(report, "Fits")
    hdr = next(r for r in f if r and r[0] == "Procedure" and r[5] == "DOF")
    assert hdr[6:8] == ["RMS", "Max |residual|"]
    fit = next(r for r in f if len(r) > 6 and r[1] == "locate-in")
    assert fit[5] == 6 and fit[6] > 0
    assert any(len(r) > 5 and r[1] == "locate-in" and r[4] == "ERS1" and isinstance(r[5], float)
               for r in f)
    assert any(len(r) > 6 and "outside the hull" in str(r[6]) for r in f)
    assert any(r and "transformed measured minus nominal" in str(r[0]) for r in f)


def test_observations_have_provenance(report):
    o = rows(report, "Observations")
    hdr = o[2]
    assert hdr[3] == "Import" and hdr[9:12] == ["Line", "Col.", "Source text"]
    first = o[3]
    assert isinstance(first[9], int) and first[11]
    imp = rows(report, "Imports")
    hdr = imp[next(i for i, r in enumerate(imp) if r and r[0] == "Import")]
    assert hdr[6:8] == ["Source file", "File SHA-256"]
    row = next(r for r in imp if r and r[0] == first[3])
    assert row[6].startswith("exports/") or row[6].endswith(".txt")
    assert len(row[7]) == 64


def test_template_branding(demo, tmp_path):
    tpl = tmp_path / "brand.yaml"
    tpl.write_text("company: ACME Metrology\ncover_fields:\n  Customer: '=Shipyard'\n"
                   "footer: Accredited lab\n")
    _, path = render_to(demo, tmp_path / "b.xlsx", template=tpl)
    s = rows(path, "Summary")
    assert s[1][0] == "ACME Metrology"
    assert find(s, "Customer")[1] == "=Shipyard"
    assert any(r and r[0] == "Accredited lab" for r in s)
    tpl.write_text("company: X\nlogo_cell: A1\n")
    with pytest.raises(InputError, match="unknown key 'logo_cell'") as exc:
        render_to(demo, tmp_path / "c.xlsx", template=tpl)
    assert exc.value.context.endswith("brand.yaml:2")


def test_out_must_be_xlsx(demo, tmp_path):
    with pytest.raises(InputError, match=r"\.xlsx"):
        render_to(demo, tmp_path / "r.pdf")


def test_opens_in_libreoffice(report, tmp_path):
    soffice = shutil.which("soffice") or shutil.which("libreoffice")
    if soffice is None:
        pytest.skip("LibreOffice (soffice) is not installed: the Calc conversion check is skipped")
    res = subprocess.run([soffice, "--headless", f"-env:UserInstallation=file://{tmp_path}/lo",
                          "--convert-to", "pdf", "--outdir", str(tmp_path), str(report)],
                         capture_output=True, text=True, timeout=180)
    pdf = tmp_path / (Path(report).stem + ".pdf")
    assert res.returncode == 0 and pdf.is_file() and pdf.stat().st_size > 10_000, res.stderr


def test_report_id_and_verdict_rules():
    from fieldcal.report.data import _verdict, report_id_for

    a = report_id_for("C", "ab" * 32, None)
    assert a == report_id_for("C", "ab" * 32, None) and a.startswith("FC-")
    assert len({a, report_id_for("C", "cd" * 32, None), report_id_for("C", "ab" * 32, a),
                report_id_for("D", "ab" * 32, None)}) == 4
    assert _verdict(["pass", "warn"]) == "warn"
    assert _verdict(["pass", "pending"]) == "incomplete"
    assert _verdict(["pending", "fail"]) == "fail" and _verdict([]) == "incomplete"
