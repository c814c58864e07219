"""The report as it prints (docs/report.md): verdict first, every deviation with its reason,
legible on A4, header and footer on every page; the content digest computed while writing
agrees with the one read back from the file; Observations split past the row limit.

The PDF checks convert with LibreOffice (soffice) and read the text boxes with poppler's
``pdftotext -bbox``; they skip, saying so, when either is not installed.
"""

from __future__ import annotations

import html
import itertools
import re
import shutil
import statistics
import subprocess
from pathlib import Path

import numpy as np
import pytest
from campaign_helpers import make_campaign, seed_site, with_station
from openpyxl import load_workbook

from fieldcal.app.campaigns import run
from fieldcal.campaign.batch_operator import BatchOperator
from fieldcal.report.contents import content_digest, read_cells
from fieldcal.report.layout import PAGE_WIDTH
from fieldcal.report.writer import render_to, write_report

EXCLUDE_REASON = "ERS1 knocked during round 2 (log entry 17)"
ACCEPT_REASON = "see NCR-1234: station B on a soft floor, QA informed"


class _Decider(BatchOperator):
    """Excludes ERS1 from the multipoint station fit, accepts the failed two-station
    transfer as a deviation, leaves every other failure standing."""

    def on_failure(self, ctx, step, report):
        if (ctx.procedure, step["id"]) == ("inner-field-multipoint", "locate-in"):
            return {"action": "exclude", "point": "ERS1", "reason": EXCLUDE_REASON}
        if (ctx.procedure, step["id"]) == ("inner-field-two-station", "transfer-a-to-b"):
            return {"action": "accept", "reason": ACCEPT_REASON}
        return None


@pytest.fixture(scope="module")
def qa(tmp_path_factory) -> Path:
    """A campaign with a failure, an exclusion and an accepted deviation (simulated blunders);
    the steps after the accepted one that fail through it carry its deviation."""
    site = with_station(seed_site(), "inner-field-multipoint", "IN", bad_round=2)
    site = with_station(site, "inner-field-two-station", "B", bad_round=2, bad_offset_mm=0.3)
    site = with_station(site, "inner-field-two-point-level", "IN", bad_round=2, bad_offset_mm=0.3)
    folder = make_campaign(tmp_path_factory.mktemp("qa"), site, "qa")
    run(folder, operator_factory=_Decider)
    return folder


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    from fieldcal.app.demo import run_demo

    folder, _, _ = run_demo(tmp_path_factory.mktemp("print") / "demo")
    return folder


@pytest.fixture(scope="module")
def mlat(tmp_path_factory) -> Path:
    """A self-calibration campaign only: no field, no consistency check."""
    P = {"M1": [0, 0, 0], "M2": [5000, 0, 0], "M3": [2500, 4330.127, 0],
         "M4": [2500, 1443.376, 4082.483]}
    rng = np.random.default_rng(3)
    folder = tmp_path_factory.mktemp("mlat") / "mlat"
    (folder / "exports").mkdir(parents=True)
    rows = ["from,to,distance,sigma"]
    for a, b in itertools.combinations(P, 2):
        for _ in range(3):
            d = np.linalg.norm(np.subtract(P[a], P[b])) + rng.normal(scale=0.01)
            rows.append(f"{a},{b},{d:.5f},0.01")
    (folder / "exports" / "d.csv").write_text("\n".join(rows) + "\n")
    (folder / "campaign.yaml").write_text(
        "campaign: MLAT-1\nsite: lab\noperator: {id: x, name: X Y}\n"
        "instrument: {model: LT, serial: '1'}\nprocedures:\n  - run: station-self-calibration\n"
        "    stations:\n      SYS: {distances: exports/d.csv}\n")
    run(folder)
    return folder


# -- without LibreOffice ---------------------------------------------------------------

def test_summary_opens_with_the_verdict_and_the_deviations(qa, tmp_path):
    data, path = render_to(qa, tmp_path / "qa.xlsx")
    s = read_cells(path)["Summary"]
    assert s[2][0] == "FAIL" == data.verdict.upper()  # row 3: the verdict band
    assert s[3][0].startswith("Overall verdict FAIL: ") and "1 failed result(s) accepted" in s[3][0]
    assert "1 point(s) excluded" in s[3][0] and "later step(s) carrying them" in s[3][0]
    head = next(i for i, r in enumerate(s) if r[:6] == ["Procedure / step", "Point", "What", None,
                                                        "Who", "When (UTC)"])
    rows = s[head + 1:head + 3]
    assert rows[0][0] == "inner-field-multipoint / locate-in" and rows[0][1] == "ERS1"
    assert rows[0][6] == EXCLUDE_REASON and rows[0][4] == "batch" and rows[0][5]
    assert rows[1][0] == "inner-field-two-station / transfer-a-to-b"
    assert rows[1][6] == ACCEPT_REASON and "accepted as a deviation" in rows[1][2]
    # failed steps are named in capitals (for black-and-white printers) and shaded red; an
    # accepted one (and those carrying it) says so, shaded amber
    assert any(r[:4] == ["inner-field-two-point-level", "average-in", "average", "FAIL"] for r in s)
    assert any(r[:4] == ["inner-field-two-station", "transfer-a-to-b", "transfer",
                         "FAIL (accepted deviation)"] for r in s)
    assert any(r[:2] == ["inner-field-two-station", "average-b"] and "carries the accepted" in r[3]
               for r in s)
    wb = load_workbook(path)
    ws = wb["Summary"]
    assert ws["A3"].fill.fgColor.rgb.endswith("C62828")
    rows = {(ws.cell(row=c.row, column=1).value, c.value): c.row for c in ws["B"] if c.value}
    red = rows[("inner-field-two-point-level", "average-in")]
    amber = rows[("inner-field-two-station", "transfer-a-to-b")]
    assert ws.cell(row=red, column=1).fill.fgColor.rgb.endswith("F4B6B6")
    assert ws.cell(row=amber, column=1).fill.fgColor.rgb.endswith("FBE3A6")


def test_each_method_sheet_lists_its_decisions(qa, tmp_path):
    _, path = render_to(qa, tmp_path / "qa.xlsx")
    cells = read_cells(path)
    flat = {name: " ".join(str(v) for r in rows for v in r if v is not None)
            for name, rows in cells.items()}
    assert EXCLUDE_REASON in flat["Inner multipoint"] and ACCEPT_REASON not in flat["Inner multipoint"]
    assert ACCEPT_REASON in flat["Inner two-station"]
    assert flat["External field"].count("none") >= 1
    assert "Table 1: external field" in flat["External field"]
    for n, sheet in ((2, "Inner multipoint"), (3, "Inner two-point-level"), (4, "Inner two-station")):
        assert f"Table {n}: inner field" in flat[sheet]
    assert all(f"Table {n}:" in flat["Consistency"] for n in (5, 6, 7))
    excluded = [r for r in cells["Fits"] if len(r) > 9 and r[1] == "locate-in" and r[4] == "ERS1"
                and r[0] == "inner-field-multipoint"]
    assert excluded and all(r[9] == "EXCLUDED from the fit" for r in excluded)


def test_no_reference_to_files_users_do_not_have(demo, mlat, tmp_path):
    for folder in (demo, mlat):
        _, path = render_to(folder, tmp_path / f"{folder.name}.xlsx")
        text = " ".join(str(v) for rows in read_cells(path).values() for r in rows for v in r)
        assert ".md" not in text and "issue" not in text.lower()


def test_only_the_sheets_that_apply(mlat, tmp_path):
    _, path = render_to(mlat, tmp_path / "m.xlsx")
    # distances are not point observations: no Imports or Observations sheet either
    assert list(read_cells(path)) == ["Summary", "Self-calibration", "Audit", "Signature"]


def test_every_sheet_fits_the_page_width_and_prints_a_header(demo, qa, mlat, tmp_path):
    for folder in (demo, qa, mlat):
        _, path = render_to(folder, tmp_path / f"{folder.name}.xlsx")
        for ws in load_workbook(path).worksheets:
            total = sum(d.width for k, d in ws.column_dimensions.items() if d.width)
            assert total <= PAGE_WIDTH[ws.page_setup.orientation] + 0.5, (ws.title, total)
            assert ws.page_setup.paperSize in ("9", 9)
            assert "Page &P of &N" in ws.oddHeader.right.text
            assert "UNSIGNED" in ws.oddFooter.left.text


def test_report_id_differs_when_the_rendering_differs(demo, tmp_path):
    a, _ = render_to(demo, tmp_path / "a.xlsx")
    b, _ = render_to(demo, tmp_path / "b.xlsx")
    tpl = tmp_path / "brand.yaml"
    tpl.write_text("company: ACME Metrology\n")
    c, _ = render_to(demo, tmp_path / "c.xlsx", template=tpl)
    assert a.report_id == b.report_id != c.report_id
    sig = [{"meaning": "prepared", "name": "N", "signer": "n", "key_id": "k" * 16,
            "signed_at": "2026-01-01T00:00:00Z"}]
    d, _ = render_to(demo, tmp_path / "d.xlsx", signatures=sig)
    assert d.report_id not in (a.report_id, c.report_id)


def _odd(folder: Path) -> Path:
    """The campaign plus an import whose texts are as awkward as texts get."""
    from fieldcal.store import Store

    with Store.open(folder / "fieldcal.db") as st:
        sha = st.add_raw_file("=cmd|' /C calc'!A0.txt", b"odd\n")
        st.add_import("extra", "X", None, sha, "delimited", "mm", [
            {"point": '=HYPERLINK("x")', "round": 1, "x": 0.1 + 0.2, "y": -0.0, "z": 1e-300,
             "line": 1, "text": "cr\r\nlf\ttab \x01 \u00e9\u4e2d "},
            {"point": " ", "round": 2, "x": 123456789.123456789, "y": 2.0, "z": 3.0, "line": 2,
             "text": ""}])
    return folder


@pytest.mark.parametrize("cells", [False, True], ids=["xml-rows", "openpyxl-cells"])
def test_digest_computed_while_writing_agrees_with_the_file(cells, demo, qa, tmp_path, monkeypatch):
    import openpyxl.xml

    if cells:  # the writer openpyxl uses when lxml is installed
        monkeypatch.setattr(openpyxl.xml, "LXML", True)
    odd = _odd(Path(shutil.copytree(demo, tmp_path / "odd")))
    for folder in (demo, qa, odd):
        _, path, content = render_to(folder, tmp_path / f"{folder.name}.xlsx", with_content=True)
        assert content == content_digest(path)
    res = write_report(odd, tmp_path / "w.xlsx")
    assert res.content_sha256 == content_digest(res.path).sha256


def test_observations_go_on_in_more_sheets_past_the_row_limit(demo, tmp_path, monkeypatch):
    from fieldcal.report import workbook

    monkeypatch.setattr(workbook, "MAX_SHEET_ROWS", 53)  # 50 observations a sheet
    data, path, content = render_to(demo, tmp_path / "split.xlsx", with_content=True)
    cells = read_cells(path)
    parts = [t for t in cells if t.startswith("Observations")]
    n = data.n_observations
    assert parts == ["Observations"] + [f"Observations ({i})" for i in range(2, len(parts) + 1)]
    assert len(parts) == -(-n // 50) and len(parts) > 1
    ids = [r[0] for t in parts for r in cells[t][3:]]
    assert len(ids) == n and ids == sorted(ids) and all(len(cells[t]) <= 53 for t in parts)
    summary = " ".join(str(v) for r in cells["Summary"] for v in r if v)
    assert f"{n} observations on {len(parts)} sheets" in summary
    assert content == content_digest(path)


# -- with LibreOffice: the PDF a QA engineer prints ----------------------------------------

def _tools():
    soffice = shutil.which("soffice") or shutil.which("libreoffice")
    if soffice is None or shutil.which("pdftotext") is None:
        pytest.skip("LibreOffice (soffice) or poppler (pdftotext) is not installed: the "
                    "printed-report checks are skipped")
    return soffice


def to_pdf(xlsx: Path, tmp: Path) -> Path:
    soffice = _tools()
    profile = tmp / "lo-profile"  # an own profile: no clash with another soffice running
    res = subprocess.run([soffice, "--headless", "--norestore",
                          f"-env:UserInstallation={profile.as_uri()}", "--convert-to", "pdf",
                          "--outdir", str(tmp), str(xlsx)],
                         capture_output=True, text=True, timeout=900)
    pdf = tmp / (xlsx.stem + ".pdf")
    assert res.returncode == 0 and pdf.is_file(), res.stderr
    return pdf


WORD = re.compile(r'<word xMin="([\d.]+)" yMin="([\d.]+)" xMax="([\d.]+)" yMax="([\d.]+)">(.*?)</word>')


def pages_of(pdf: Path) -> list[list[tuple[float, str]]]:
    """Per page: (height in pt, text) of every word."""
    out = subprocess.run(["pdftotext", "-bbox", str(pdf), "-"], capture_output=True, text=True,
                         timeout=300, check=True).stdout
    return [[(float(m[4]) - float(m[2]), html.unescape(m[5])) for m in WORD.finditer(p)]
            for p in out.split("<page ")[1:]]


def _squash(s: str) -> str:
    return re.sub(r"\s+", "", s)


def printed(text: str, words: list[str]) -> bool:
    """Is ``text`` printed among ``words`` (one page's, in drawing order)? A wrapped cell's
    lines may be drawn interleaved with its neighbours' lines, so: its characters in order,
    and each of its words (4 letters or more) whole."""
    page = _squash(" ".join(words))
    it = iter(page)
    in_order = all(ch in it for ch in _squash(text))
    return in_order and all(w in page for w in text.split() if len(w) >= 4)


@pytest.mark.parametrize("which", ["demo", "qa"])
def test_printed_report_is_legible_verdict_first_reasons_shown(which, demo, qa, tmp_path):
    _tools()
    folder = {"demo": demo, "qa": qa}[which]
    data, xlsx = render_to(folder, tmp_path / f"{which}.xlsx")
    pages = pages_of(to_pdf(xlsx, tmp_path))
    assert len(pages) > 5
    for i, words in enumerate(pages, start=1):
        heights = [h for h, _ in words]
        assert statistics.median(heights) >= 8.0, f"page {i}: median word height {statistics.median(heights):.1f} pt"
        text = " ".join(w for _, w in words)
        assert "###" not in text, f"page {i} prints ###"
        assert data.report_id in text and f"Page {i} of {len(pages)}" in text, f"page {i}: header"
        assert "UNSIGNED" in text, f"page {i}: footer"
    first = [w for _, w in pages[0]]
    assert data.verdict.upper() in first and "Deviations" in first
    assert max(h for h, w in pages[0] if w == data.verdict.upper()) >= 20  # in large type
    for d in data.decisions:
        assert any(printed(d.reason, [w for _, w in p]) for p in pages), d.reason
    if which == "qa":
        assert [d.kind for d in data.decisions].count("exclusion") == 1
        assert any(d.reason == ACCEPT_REASON for d in data.decisions)
        assert printed(EXCLUDE_REASON, first)
        assert not printed("a reason nobody wrote down", first)
