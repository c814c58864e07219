"""Reports: the campaign store rendered as an .xlsx, signed and verified (docs/report.md,
docs/records.md).

    from fieldcal.report.writer import write_report, render_to, demo_sign, ReportResult
    from fieldcal.report import keys, signing, verify

Writing is fieldcal/report/writer.py. The package itself holds only the name of the reports
folder, so that importing it (``fieldcal verify``, ``fieldcal keys``) stays as light as the
standard library and the campaign folder's names.
"""

from __future__ import annotations

from fieldcal.campaign.folder import REPORT_DIR

__all__ = ["REPORT_DIR"]
