"""The xlsx file itself: its SHA-256, the bounds checked before any XML is parsed, and
openpyxl-read cell values (for tests and tools; never read a report back as data)."""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path

from fieldcal.errors import InputError

MAX_MEMBERS = 2000
MAX_UNCOMPRESSED = 512 * 1024 * 1024
MAX_RATIO = 200.0
_CHUNK = 1 << 20


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(_CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


def check_zip(path) -> None:
    """Refuse what is not a plausible xlsx before any XML is parsed."""
    p = Path(path)
    try:
        with zipfile.ZipFile(p) as zf:
            infos = zf.infolist()
    except FileNotFoundError:
        raise InputError("report not found", context=str(p)) from None
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise InputError(f"not an xlsx file (not a readable zip: {exc})", context=str(p)) from None
    if len(infos) > MAX_MEMBERS:
        raise InputError(f"the xlsx has {len(infos)} zip members (at most {MAX_MEMBERS})",
                         context=str(p))
    total = sum(i.file_size for i in infos)
    packed = sum(i.compress_size for i in infos) or 1
    if total > MAX_UNCOMPRESSED:
        raise InputError(f"the xlsx unpacks to {total} bytes (at most {MAX_UNCOMPRESSED})",
                         context=str(p))
    if total / packed > MAX_RATIO:
        raise InputError(f"the xlsx compression ratio {total / packed:.0f} is implausible "
                         f"(at most {MAX_RATIO:g}; a zip bomb?)", context=str(p))
    names = {i.filename for i in infos}
    if "[Content_Types].xml" not in names or "xl/workbook.xml" not in names:
        raise InputError("not an xlsx file (no [Content_Types].xml / xl/workbook.xml)",
                         context=str(p))


def defused() -> None:
    try:
        import defusedxml  # noqa: F401  (a presence check: openpyxl parses with it when installed)
    except ImportError:
        raise InputError("defusedxml is not installed: fieldcal will not parse xlsx XML "
                         "without it", hint="pip install defusedxml") from None


def read_cells(path) -> dict[str, list[list]]:
    """Every sheet's values (rows of values, trailing empties kept as None): for tests."""
    check_zip(path)
    from openpyxl import load_workbook  # lazy import: openpyxl only where a workbook is read

    wb = load_workbook(str(path), read_only=True)
    try:
        return {ws.title: [list(r) for r in ws.iter_rows(values_only=True)]
                for ws in wb.worksheets}
    finally:
        wb.close()
