"""The report's sheets in their order, rendered into one write-only Book (docs/report.md).

The sheet modules build on workbook.py's cells and styles; this module sits above them all.
"""

from __future__ import annotations

from fieldcal.report import network_sheet, record_sheets, sheets, workbook
from fieldcal.report.book import Book
from fieldcal.report.layout import CELL, Print
from fieldcal.report.workbook import clean_text


def load_renderers() -> None:
    """Load what :func:`render` needs on its first report besides these modules (openpyxl's
    write-only workbook, styles and charts): a batch does it once before its workers fork, so
    they share it instead of each loading it (docs/performance.md)."""
    # lazy import: openpyxl's charts, imported by report/chart.py when a sheet has one
    from openpyxl.chart import BarChart, LineChart  # noqa: F401

    book = Book({})
    book.sheet("Summary")
    book.styles.array(CELL)


def render(data, branding, signatures: list[dict] | None = None):
    """The report of ``data`` (ReportData) as a write-only Book; only the sheets that apply,
    in this order: Summary, the field sheets, Consistency, Self-calibration, Network adjustment,
    Fits, Imports,
    Observations (more sheets past Excel's row limit), Audit, Signature (docs/report.md)."""
    sigs = signatures or []
    book = Book({"report_id": data.report_id, "campaign": data.campaign,
                 "signed": ("SIGNED when written: " + ", ".join(
                     f"{s['meaning']} by {s['name']}" for s in sigs)) if sigs else
                 "UNSIGNED when written (see fieldcal verify)"})
    obs_titles = (record_sheets.observation_sheet_titles(data.n_observations, workbook.MAX_SHEET_ROWS)
                  if data.n_observations else [])

    def one(name: str, fn, *args, orientation: str = "landscape") -> None:
        sh = book.sheet(name, Print(orientation))
        fn(sh, data, *args)
        book.write(sh)

    one("Summary", sheets.summary, branding, sigs, obs_titles)
    for name, title in sheets.field_sheets(data):
        one(title, sheets.field_sheet, name, orientation="portrait")
    if sheets.has_consistency(data):
        one("Consistency", sheets.consistency)
    if any(s.kind == "selfcal" and s.result.get("points") for s in data.steps):
        one("Self-calibration", sheets.selfcal, orientation="portrait")
    if network_sheet.has_network(data):
        one("Network adjustment", network_sheet.network)
    if record_sheets.has_fits(data):
        one("Fits", record_sheets.fits)
    if data.imports:
        one("Imports", record_sheets.imports)
    if data.n_observations:
        record_sheets.observations(book, data, workbook.MAX_SHEET_ROWS)
    record_sheets.audit(book, data, workbook.MAX_SHEET_ROWS)
    one("Signature", record_sheets.signature, sigs, orientation="portrait")
    props = book.wb.properties
    props.creator = f"fieldcal {data.tool_version}"
    props.title = clean_text(f"fieldcal report {data.report_id} ({data.campaign})")
    props.identifier = data.report_id
    return book
