"""Worksheet cell values read straight from an .xlsx zip, without openpyxl.

Why (docs/startup-and-import.md): importing openpyxl costs more than reading a small export,
and its read-only reader manages about 13,000 rows/s. Tracker exports written by Excel,
LibreOffice, openpyxl or a tracker's own software have simple sheet XML, ``<row r="2"><c
r="A2" t="s"><v>0</v></c>...</row>``; this module reads exactly that, a whole sheet per regular
expression pass, and gives the values openpyxl's read-only ``iter_rows(values_only=True)``
gives (numbers as int or float by the same rule, shared and inline strings, booleans, error
texts, formulas' cached values). A sheet with date- or time-formatted cells is left to
openpyxl, which turns them into dates.

Anything else (another namespace prefix, a DTD, rich inline text, ``t="d"`` or date-formatted
cells, a cell without its reference, a bad shared-string index, a number Python cannot read) raises
:class:`Unsupported`, and the caller reads the workbook with openpyxl instead, so an odd file
is never misread here: it is read the slow way. The small XML parts (workbook, relationships,
shared strings with phonetic runs) are parsed with defusedxml.
"""

from __future__ import annotations

import io
import re
import zipfile
import zlib
from dataclasses import dataclass

from fieldcal.cellref import COLUMN_NUMBERS, column_letters, column_number
from fieldcal.errors import InputError

_NS_MAIN = "http://schemas.openxmlformats.org/spreadsheetml/2006/main"
_NS_REL = "http://schemas.openxmlformats.org/officeDocument/2006/relationships"
_NS_PKG = "http://schemas.openxmlformats.org/package/2006/relationships"

def _cell_pattern(capture: bool) -> str:
    """One ``<c>`` element of the simple form: reference, optional style and type, an optional
    formula, then a value or a one-run inline string. ``capture``: groups for the reference
    letters and row, the type, the value and the inline text."""
    g = "(" if capture else "(?:"
    return (rf'<c r="{g}[A-Z]{{1,3}}){g}\d+)"(?: s="\d*")?(?: t="{g}\w*)")?(?: s="\d*")?'
            r'(?: (?:cm|vm|ph)="[^"]*")*\s*+(?:/>|>'
            r'(?:<f(?: [^>]*)?/>|<f(?: [^>]*)?>[^<]*</f>)?'
            rf'(?:<v>{g}[^<]*)</v>|<v ?/>|{g}<is><t(?: [^>]*)?>[^<]*</t></is>))?</c>)')


CELL_RE = re.compile(_cell_pattern(True))
# a whole sheetData body made only of rows of such cells (checked before anything is read;
# possessive whitespace so a crafted file cannot make the check backtrack)
_BODY_RE = re.compile(r'(?:\s*+(?:<row [^>]*/>|<row r="\d+"[^>]*>(?:\s*+' + _cell_pattern(False)
                      + r')*+\s*+</row>))*+\s*+')
ROW_RE = re.compile(r'<row r="(\d+)"[^>]*?(?:/>|>(.*?)</row>)', re.S)
_ENTITY = re.compile(r"&(?:(amp|lt|gt|quot|apos)|#(\d+)|#x([0-9a-fA-F]+));")
_NAMED = {"amp": "&", "lt": "<", "gt": ">", "quot": '"', "apos": "'"}
MAX_ROWS = 1_048_576
MAX_SHEET_BYTES = 128 * 1024 * 1024  # sheet XML read whole here (about a million rows of points)
MAX_COLUMN = 16_384


class Unsupported(Exception):
    """This workbook needs the general reader (openpyxl)."""


# a member that cannot be read: the general reader reports the damage
_ZIP_ERRORS = (KeyError, zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError,
               NotImplementedError, RuntimeError)


def _unescape(text: str) -> str:
    """XML character references and the five predefined entities (no DTD is read, so any
    other ``&`` means a file this reader does not handle)."""
    if "&" not in text:
        return text
    if "&" in _ENTITY.sub("", text):
        raise Unsupported("entity")

    def one(m):
        if m.group(1):
            return _NAMED[m.group(1)]
        code = int(m.group(2)) if m.group(2) else int(m.group(3), 16)
        if not 0 < code <= 0x10FFFF:
            raise Unsupported("bad character reference")
        return chr(code)

    return _ENTITY.sub(one, text)


def _xml(zf: zipfile.ZipFile, name: str):
    from defusedxml import ElementTree  # lazy import: defusedxml only when a sheet is parsed

    try:
        data = zf.read(name)
    except _ZIP_ERRORS:
        raise Unsupported(f"no readable {name}") from None
    try:
        return ElementTree.fromstring(data)
    except Exception:  # noqa: BLE001 - any parse problem: let the general reader report it
        raise Unsupported(f"bad {name}") from None


def _text_of(si) -> str:
    """The text of a shared string: its ``t`` runs, not its phonetic (``rPh``) runs."""
    t = si.find(f"{{{_NS_MAIN}}}t")
    if t is not None:
        return t.text or ""
    return "".join(r.findtext(f"{{{_NS_MAIN}}}t") or "" for r in si.findall(f"{{{_NS_MAIN}}}r"))


# number formats openpyxl reads as dates or times: the built-in ones, and any custom code with
# a date or time letter outside quotes and brackets (erring towards "date" only costs speed)
_DATE_FORMAT_IDS = frozenset((*range(14, 23), *range(27, 37), *range(45, 48), *range(50, 59)))
_QUOTED = re.compile(r'"[^"]*"|\[[^\]]*\]|\\.')


def _is_date_format(code: str) -> bool:
    return bool(re.search(r"[dmyhs]", _QUOTED.sub("", code), re.I)) and code.lower() != "general"


def _date_styles(zf: zipfile.ZipFile) -> frozenset[int]:
    """Indices of the cell styles whose number format is a date or time."""
    if "xl/styles.xml" not in zf.namelist():
        return frozenset()
    styles = _xml(zf, "xl/styles.xml")
    custom = {}
    for f in styles.iter(f"{{{_NS_MAIN}}}numFmt"):
        try:
            custom[int(f.get("numFmtId", ""))] = f.get("formatCode", "")
        except ValueError:
            raise Unsupported("numFmt") from None
    xfs = styles.find(f"{{{_NS_MAIN}}}cellXfs")
    out = set()
    for i, xf in enumerate(xfs.findall(f"{{{_NS_MAIN}}}xf") if xfs is not None else ()):
        try:
            fid = int(xf.get("numFmtId", "0"))
        except ValueError:
            raise Unsupported("numFmtId") from None
        if fid in custom and _is_date_format(custom[fid]) or fid not in custom and fid in _DATE_FORMAT_IDS:
            out.add(i)
    return frozenset(out)


@dataclass
class Book:
    zf: zipfile.ZipFile
    sheetnames: list[str]
    parts: dict[str, str]
    strings: list[str]
    date_styles: frozenset = frozenset()
    proven: dict | None = None  # zip member -> sheet XML proven simple (fieldcal.io.xlsx_scan)

    def rows(self, sheet: str):
        """The sheet's rows from row 1 on, each a list of values (None where empty); a row
        that is missing in the file comes as an empty list, as openpyxl gives it."""
        try:
            if self.zf.getinfo(self.parts[sheet]).file_size > MAX_SHEET_BYTES:
                raise Unsupported("large sheet: openpyxl streams it in less memory")
            part = self.parts[sheet]
            known = (self.proven or {}).get(part)
            data = known if known is not None else self.zf.read(part)
        except _ZIP_ERRORS:
            raise Unsupported("sheet part") from None
        if b"<!" in data[:4096] and (b"<!DOCTYPE" in data or b"<!ENTITY" in data):
            raise Unsupported("DTD")
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            raise Unsupported("encoding") from None
        head = text[:200]
        if head.startswith("<?xml") and "encoding" in head.split("?>", 1)[0] and \
                not re.search(r'encoding="utf-8"', head.split("?>", 1)[0], re.I):
            raise Unsupported("encoding")
        start = text.find("<sheetData")
        if start < 0:
            raise Unsupported("no sheetData")
        open_end = text.find(">", start)
        if text[open_end - 1] == "/":
            return iter(())
        end = text.find("</sheetData>", open_end)
        if end < 0:
            raise Unsupported("unterminated sheetData")
        body = text[open_end + 1:end]
        if known is None and _BODY_RE.fullmatch(body) is None:  # (a proven body has that form)
            raise Unsupported("sheet XML outside the simple form")
        if self.date_styles and re.search(
                r' s="(?:{})"'.format("|".join(map(str, sorted(self.date_styles)))), body):
            raise Unsupported("date-formatted cells: openpyxl turns them into dates")
        return _regular_rows(body, self.strings) or self._rows(body)

    def _rows(self, body: str):
        return _row_values(body, self.strings)


def _row_values(body: str, strings: list[str]):
    """The rows of a body in the simple form, one regular expression pass per row."""
    columns = COLUMN_NUMBERS
    expected = 1
    for m in ROW_RE.finditer(body):
        number_text = m.group(1)
        number = int(number_text)
        if number < expected or number > MAX_ROWS:
            raise Unsupported("rows out of order")
        while expected < number:
            yield []
            expected += 1
        values: list = []
        append = values.append
        try:
            for letters, row, kind, v, inline in CELL_RE.findall(m.group(2) or ""):
                if row != number_text:
                    raise Unsupported("cell reference")
                col = columns.get(letters) or column_number(letters)
                have = len(values)
                if col != have + 1:  # a gap (empty cells are not written) or disorder
                    if col <= have or col > MAX_COLUMN:
                        raise Unsupported("cell reference")
                    values.extend([None] * (col - 1 - have))
                append(_value(kind, v, inline, strings))
        except (ValueError, IndexError):  # a bad number or shared-string index
            raise Unsupported("cell value") from None
        yield values
        expected = number + 1


def _value(kind: str, v: str, inline: str, strings: list[str]):
    """One cell's value as openpyxl gives it; ValueError or IndexError for a bad number or
    shared-string index, :class:`Unsupported` for a type this reader leaves to openpyxl."""
    if not kind or kind == "n":
        # openpyxl's rule: a '.', 'e' or 'E' makes a float, anything else an int
        return (float(v) if "." in v or "e" in v or "E" in v else int(v)) if v else None
    if kind == "s":
        return strings[int(v)] if v else None
    if kind == "inlineStr":  # '<is><t ...>text</t></is>'; none without <is>
        return _unescape(inline[inline.index(">", 4) + 1:-9]) if inline else None
    if kind in ("str", "e"):
        return _unescape(v) if v else None
    if kind == "b":
        return bool(int(v)) if v else None
    raise Unsupported(f"cell type {kind}")


_INT_TEXT = re.compile(r"^[^.eE\n]*$", re.M)
_ROW_NUMBER = re.compile(r'<row r="(\d+)"')
_LAYOUT_TOKEN = re.compile(r'<v>[^<]*</v>|(<t(?: [^>]*)?>)[^<]*</t>|<c r="([A-Z]{1,3})\d+"|<row r="\d+"')


def _layout(row: str):
    """A pattern matching every row laid out as ``row`` (the sheet's last row): its row number
    and each cell's value or inline text as groups, the cells' references tied to the row
    number; and the cells' (letters, kind, has a group). None for a row without cells."""
    cells = CELL_RE.findall(row)
    if not cells:
        return None
    parts, pos, groups = [], 0, 0
    for m in _LAYOUT_TOKEN.finditer(row):
        parts.append(re.escape(row[pos:m.start()]))
        text = m.group(0)
        if text.startswith("<row"):
            parts.append(r'<row r="(\d+)"')
        elif text.startswith("<c"):
            parts.append(f'<c r="{m.group(2)}\\1"')
        elif text.startswith("<v"):
            parts.append(r"<v>([^<]*)</v>")
            groups += 1
        else:
            parts.append(re.escape(m.group(1)) + r"([^<]*)</t>")
            groups += 1
        pos = m.end()
    parts.append(re.escape(row[pos:]))
    if [c[0] for c in cells] != [column_letters(j) for j in range(1, len(cells) + 1)]:
        return None  # a gap (an empty cell not written) or disorder
    if groups != len(cells) or any((kind == "inlineStr") != bool(inline) for _, _, kind, _, inline in cells):
        return None  # each cell one value (not <v/>, not an empty cell), of its kind's form
    return re.compile("".join(parts)), cells


@dataclass
class Regular:
    """A sheet read column-wise by :func:`_regular_rows`: the first few rows (``head``, from
    row 1), then the row numbers and the columns of the rows laid out alike. Iterating gives
    the rows exactly as :meth:`Book.rows` gives them (a missing row as an empty list); a reader
    that wants columns takes ``numbers`` and ``columns`` as they are."""

    head: list
    numbers: list[int]
    columns: list[list]

    def __iter__(self):
        yield from self.head
        expected = len(self.head) + 1
        if self.numbers[-1] - self.numbers[0] == len(self.numbers) - 1:  # no row missing
            yield from ([] for _ in range(self.numbers[0] - expected))
            yield from map(list, zip(*self.columns))
            return
        for number, row in zip(self.numbers, map(list, zip(*self.columns))):
            yield from ([] for _ in range(number - expected))
            yield row
            expected = number + 1


def _regular_rows(body: str, strings: list[str]) -> Regular | None:
    """The rows of a body (already in the simple form) whose rows after the first few are all
    laid out as its last row (the usual export: a header, then rows of the same cells): those
    read by one pattern, column by column, the first few by :meth:`Book._rows` rules; None for
    any doubt (then that reader runs, and raises or falls back exactly as it does)."""
    body = body.rstrip()
    last = body.rfind("<row ")
    layout = _layout(body[last:]) if last >= 0 else None
    if layout is None:
        return None
    pattern, cells = layout
    first = pattern.search(body)
    if first is None:
        return None
    found = pattern.findall(body, first.start())
    if len(found) != body.count("<row ", first.start()):
        return None
    columns = list(zip(*found))
    numbers = columns[0]
    try:
        head = list(_row_values(body[:first.start()], strings))
        values = [_column(kind, col, strings) for (_, _, kind, _, _), col in zip(cells, columns[1:])]
        numbers = list(map(int, numbers))
    except (ValueError, IndexError, Unsupported):
        return None
    if any(a >= b for a, b in zip(numbers, numbers[1:])) or numbers[-1] > MAX_ROWS \
            or numbers[0] <= len(head):
        return None
    return Regular(head, numbers, values)


def _column(kind: str, vs: tuple, strings: list[str]) -> list:
    """One column's values (raw texts of cells of one kind), as :func:`_value` gives them."""
    if kind in ("", "n") and "" not in vs:
        numbers = list(map(float, vs))
        # the texts without '.', 'e' or 'E' are ints (openpyxl's rule, as in _value)
        joined = "\n".join(vs)
        if joined.count("\n") != len(vs) - 1:  # a value holds a line break
            ints = [i for i, x in enumerate(vs) if "." not in x and "e" not in x and "E" not in x]
        else:
            ints, i, at = [], 0, 0
            for m in _INT_TEXT.finditer(joined):
                i += joined.count("\n", at, m.start())
                at = m.start()
                ints.append(i)
        for i in ints:
            numbers[i] = int(vs[i])
        return numbers
    if kind == "inlineStr":
        return [_unescape(x) for x in vs]
    return [_value(kind, v, "", strings) for v in vs]


def open_book(raw: bytes) -> Book:
    """The workbook's sheets (in workbook order) and shared strings; the zip must already
    have passed :func:`fieldcal.io.xlsx.check_zip`."""
    try:
        import defusedxml.ElementTree  # noqa: F401  (a presence check)
    except ImportError:
        raise InputError("Excel import needs the defusedxml package", hint="pip install defusedxml") from None
    try:
        zf = zipfile.ZipFile(io.BytesIO(raw))
    except (zipfile.BadZipFile, ValueError, OSError):
        raise Unsupported("zip") from None
    wb = _xml(zf, "xl/workbook.xml")
    rels = _xml(zf, "xl/_rels/workbook.xml.rels")
    targets = {r.get("Id"): r.get("Target", "") for r in rels.iter(f"{{{_NS_PKG}}}Relationship")}
    names, parts = [], {}
    sheets = wb.find(f"{{{_NS_MAIN}}}sheets")
    if sheets is None:
        raise Unsupported("no sheets")
    for s in sheets.iter(f"{{{_NS_MAIN}}}sheet"):
        name, rid = s.get("name"), s.get(f"{{{_NS_REL}}}id")
        target = targets.get(rid)
        if not name or not target:
            raise Unsupported("sheet without a part")
        target = target.lstrip("/") if target.startswith("/") else "xl/" + target
        names.append(name)
        parts[name] = re.sub(r"[^/]+/\.\./", "", target)
    strings: list[str] = []
    if "xl/sharedStrings.xml" in zf.namelist():
        sst = _xml(zf, "xl/sharedStrings.xml")
        strings = [_text_of(si) for si in sst.iter(f"{{{_NS_MAIN}}}si")]
    return Book(zf, names, parts, strings, _date_styles(zf))
