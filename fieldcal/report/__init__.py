"""Reports: the campaign store rendered as an .xlsx, signed and verified (docs/report.md,
docs/records.md).

    from fieldcal.report import write_report, render_to, demo_sign, ReportResult
    from fieldcal.report import keys, signing, verify

Writing is fieldcal/report/writer.py; its names are importable from the package but loaded on
first use, so that importing the package (``fieldcal verify``, ``fieldcal keys``) stays as light
as the standard library and the campaign folder's names.
"""

from __future__ import annotations

from fieldcal.campaign.folder import REPORT_DIR

_WRITER = ("ReportResult", "default_path", "demo_sign", "render_to", "write_report")
__all__ = ["REPORT_DIR", *_WRITER]


def __getattr__(name: str):
    # lazy import (start-up time): the writer pulls the manifest, pydantic and numpy
    if name in _WRITER:
        from fieldcal.report import writer

        return getattr(writer, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
