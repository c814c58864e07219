"""Validation of an .xlsx workbook's parts before any reader parses them (docs/records.md).

Whatever reads the cells afterwards (openpyxl, or a faster reader), these checks run first
on the raw zip, so a hostile workbook is refused with ``file[sheet]!cell`` and exit 2:

- zip members: only stored or deflated (no other compression method, no encryption);
- every worksheet's XML is well formed (a truncated sheet names the sheet and XML line);
- every cell reference is a valid A1 reference inside Excel's grid (XFD1048576);
- every cell type is one Excel writes; a number cell's value is a short decimal number
  (no 5,000-digit integers), a boolean 0 or 1, a shared string index within the table.
"""

from __future__ import annotations

import io
import posixpath
import re
import zipfile
import zlib
from datetime import datetime
from xml.etree.ElementTree import ParseError
from xml.parsers import expat

from fieldcal.cellref import COLUMN_NUMBERS, column_letters, column_number
from fieldcal.errors import FormatError, InputError
from fieldcal.io.xlsx_scan import proven_clean

NS_MAIN = "{http://schemas.openxmlformats.org/spreadsheetml/2006/main}"
NS_REL = "{http://schemas.openxmlformats.org/officeDocument/2006/relationships}"
NS_PKG_REL = "{http://schemas.openxmlformats.org/package/2006/relationships}"
CELL_REF = re.compile(r"^\$?([A-Z]{1,3})\$?([1-9][0-9]{0,6})$")
NUMBER = re.compile(r"^[ ]*[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d{1,4})?[ ]*$")
MAX_NUMBER_CHARS = 64
MAX_COL, MAX_ROW = 16384, 1048576
TYPES = {None, "n", "s", "str", "inlineStr", "b", "e", "d"}
ALLOWED_COMPRESSION = (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED)


def _sheet_names(zf: zipfile.ZipFile, path: str) -> dict[str, str]:
    """zip member -> sheet name, from the workbook and its relationships (best effort)."""
    from defusedxml import ElementTree as ET  # lazy import: defusedxml only when a workbook is checked

    try:
        wb = ET.fromstring(zf.read("xl/workbook.xml"))
        rels = ET.fromstring(zf.read("xl/_rels/workbook.xml.rels"))
    except (KeyError, ParseError, ValueError, OSError, zipfile.BadZipFile, EOFError,
            NotImplementedError, RuntimeError):
        return {}
    except Exception:  # noqa: BLE001 - defusedxml refusals (entities, DTDs): the reader reports them
        return {}
    targets = {}
    for r in rels.iter(f"{NS_PKG_REL}Relationship"):
        t = r.get("Target") or ""
        t = t.lstrip("/") if t.startswith("/") else posixpath.normpath(posixpath.join("xl", t))
        targets[r.get("Id")] = t
    out = {}
    for s in wb.iter(f"{NS_MAIN}sheet"):
        target = targets.get(s.get(f"{NS_REL}id"))
        if target:
            out[target] = s.get("name") or target
    return out


def check_members(raw: bytes, path: str) -> None:
    """Refuse compression methods and encryption that an .xlsx never uses."""
    with zipfile.ZipFile(io.BytesIO(raw)) as zf:
        for info in zf.infolist():
            if info.compress_type not in ALLOWED_COMPRESSION:
                raise FormatError(f"zip member {info.filename!r} uses compression method "
                                  f"{info.compress_type} (an .xlsx is stored or deflated only)",
                                  context=path)
            if info.flag_bits & 0x1:
                raise FormatError(f"zip member {info.filename!r} is encrypted", context=path,
                                  hint="save the workbook without a password")


def check_workbook(raw: bytes, path: str) -> dict[str, bytes]:
    """Every check of the module docstring; FormatError naming ``file[sheet]!cell``. Returns
    the XML of the sheets proven to have the usual simple layout, by zip member (the direct
    reader then neither unpacks nor re-checks them, docs/startup-and-import.md)."""
    try:
        from defusedxml import ElementTree as ET  # a presence check, and the parser
    except ImportError:
        raise InputError("Excel import needs the defusedxml package", hint="pip install defusedxml") from None

    check_members(raw, path)
    with zipfile.ZipFile(io.BytesIO(raw)) as zf:
        names = _sheet_names(zf, path)
        n_shared = _shared_count(zf)
        proven: dict[str, bytes] = {}
        members = [i.filename for i in zf.infolist()
                   if i.filename.startswith("xl/worksheets/") and i.filename.endswith(".xml")]
        for member in members:
            sheet = names.get(member, member)
            where = f"{path}[{sheet}]"
            try:
                if not _check_sheet_fast(zf, member, where, n_shared, proven):
                    with zf.open(member) as fh:
                        _check_sheet(ET.iterparse(fh, events=("start", "end")), where, n_shared)
            except ParseError as exc:
                line, col = getattr(exc, "position", (0, 0))
                raise FormatError(f"the sheet's XML is malformed or truncated at XML line {line}, "
                                  f"column {col}", context=where) from None
            except (zipfile.BadZipFile, EOFError, OSError, zlib_error()) as exc:
                raise FormatError(f"the sheet cannot be unpacked ({type(exc).__name__}: {exc})",
                                  context=where) from None
            except FormatError:
                raise
            except LookupError as exc:  # an XML declaration naming an encoding Python lacks
                raise FormatError(f"the sheet's XML declares an unknown encoding ({exc})",
                                  context=where) from None
            except ValueError as exc:  # defusedxml refusals (entities, DTDs) are ValueErrors
                raise FormatError(f"the sheet's XML is refused ({type(exc).__name__}: {exc})",
                                  context=where) from None
    return proven


def zlib_error():
    return zlib.error


def _shared_count(zf: zipfile.ZipFile) -> int | None:
    from defusedxml import ElementTree as ET  # lazy import: defusedxml only when a workbook is checked

    try:
        with zf.open("xl/sharedStrings.xml") as fh:
            n = 0
            for _, el in ET.iterparse(fh, events=("end",)):
                if el.tag == f"{NS_MAIN}si":
                    n += 1
                    el.clear()
            return n
    except KeyError:
        return 0
    except Exception:  # noqa: BLE001 - a broken string table is the reader's to report
        return None


def _check_sheet(events, where: str, n_shared: int | None) -> None:
    row_number, next_col = 0, 1
    for kind, el in events:
        if el.tag == f"{NS_MAIN}row":
            if kind == "start":
                r = el.get("r")
                row_number = int(r) if r is not None and r.isdigit() and len(r) < 9 \
                    else row_number + 1
                next_col = 1
            else:
                el.clear()
            continue
        if kind != "end" or el.tag != f"{NS_MAIN}c":
            continue
        ref = el.get("r")
        if ref is not None:
            m = CELL_REF.match(ref)
            if not m or column_number(m.group(1)) > MAX_COL or int(m.group(2)) > MAX_ROW:
                raise FormatError(f"bad cell reference {ref[:40]!r} (expected A1 .. XFD1048576)",
                                  context=f"{where}!{ref[:40]}")
            cell = ref.replace("$", "")
            next_col = column_number(m.group(1)) + 1
        else:
            cell = f"{column_letters(next_col)}{row_number}"
            next_col += 1
        t = el.get("t")
        if t not in TYPES:
            raise FormatError(f"unknown cell type {t[:20]!r}", context=f"{where}!{cell}")
        v = el.find(f"{NS_MAIN}v")
        text = None if v is None else (v.text or "")
        if text is not None:
            _check_value(t, text, f"{where}!{cell}", n_shared)
        el.clear()


def _check_sheet_fast(zf: zipfile.ZipFile, member: str, where: str, n_shared: int | None,
                      proven: dict | None = None) -> bool:
    """The checks of :func:`_check_sheet` with expat's own callbacks (no element tree, about a
    third of the cost), for a sheet that cannot hold a DTD (no ``<!`` at all, so nothing for
    defusedxml to refuse). False when it does not apply (then the general check runs); a bad
    cell or malformed XML raises as there, in the same document order."""
    info = zf.getinfo(member)
    if info.file_size > MAX_FAST_SHEET_BYTES:
        return False
    try:
        data = zf.read(member)
    except Exception:  # noqa: BLE001 - damage is the general check's to report, in its order
        return False
    if proven_clean(data, n_shared):  # the usual simple layout, proven byte-wise
        if proven is not None:
            proven[member] = data
        return True
    if b"<!" in data:
        return False
    state = {"row": 0, "next": 1}
    row_tag, cell_tag, value_tag = f"{NS_MAIN[1:-1]}}}row", f"{NS_MAIN[1:-1]}}}c", f"{NS_MAIN[1:-1]}}}v"
    # the open elements: [name, what]; what is a cell's [ref, type, value text parts or None],
    # or for the value element being read the list its text goes to (None once a child began:
    # ElementTree's text is what comes before the first child)
    stack: list[list] = []

    def start(name, attrs):
        parent = stack[-1] if stack else None
        what = None
        if name == row_tag:
            r = attrs.get("r")
            state["row"] = int(r) if r is not None and r.isdigit() and len(r) < 9 else state["row"] + 1
            state["next"] = 1
        elif name == cell_tag:
            what = [attrs.get("r"), attrs.get("t"), None]
        elif name == value_tag and parent is not None and parent[0] == cell_tag and parent[1][2] is None:
            what = parent[1][2] = []  # the cell's first <v>
        if parent is not None and parent[0] == value_tag:
            parent[1] = None
        stack.append([name, what])

    def chars(data):
        if stack and stack[-1][0] == value_tag and stack[-1][1] is not None:
            stack[-1][1].append(data)

    def end(name):
        name, what = stack.pop()
        if name == cell_tag:
            ref, t, parts = what
            _check_cell(ref, t, None if parts is None else "".join(parts), where, n_shared, state)

    parser = expat.ParserCreate(namespace_separator="}")
    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = chars
    parser.buffer_text = True
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        err = ParseError(str(exc))
        err.position = (exc.lineno, exc.offset)
        raise err from None
    return True


MAX_FAST_SHEET_BYTES = 256 * 1024 * 1024


def _check_cell(ref, t, text, where: str, n_shared: int | None, state: dict) -> None:
    """One ``<c>``: its reference (or the next one in its row), type and value."""
    if ref is not None:
        m = CELL_REF.match(ref)
        if m:
            letters, row = m.groups()
            col = COLUMN_NUMBERS.get(letters) or column_number(letters)
        if not m or col > MAX_COL or int(row) > MAX_ROW:
            raise FormatError(f"bad cell reference {ref[:40]!r} (expected A1 .. XFD1048576)",
                              context=f"{where}!{ref[:40]}")
        cell = ref.replace("$", "") if "$" in ref else ref
        state["next"] = col + 1
    else:
        cell = f"{column_letters(state['next'])}{state['row']}"
        state["next"] += 1
    if t not in TYPES:
        raise FormatError(f"unknown cell type {t[:20]!r}", context=f"{where}!{cell}")
    if text is not None:
        _check_value(t, text, f"{where}!{cell}", n_shared)


def _check_value(t: str | None, text: str, where: str, n_shared: int | None) -> None:
    shown = text[:20] + ("..." if len(text) > 20 else "")
    if t in (None, "n"):
        if len(text) > MAX_NUMBER_CHARS or not NUMBER.match(text):
            raise FormatError(f"a number cell holds {shown!r} ({len(text)} characters), not a "
                              "number", context=where)
    elif t == "b" and text.strip() not in ("0", "1"):
        raise FormatError(f"a boolean cell holds {shown!r}, not 0 or 1", context=where)
    elif t == "s":
        if not text.strip().isdigit() or len(text) > 12 or \
                (n_shared is not None and int(text) >= n_shared):
            raise FormatError(f"a shared-string cell points to {shown!r}, outside the workbook's "
                              "string table", context=where)
    elif t == "d":

        try:
            datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
        except ValueError:
            raise FormatError(f"a date cell holds {shown!r}, not an ISO 8601 date", context=where) from None
