"""A byte-level proof that a worksheet passes the cell checks of fieldcal.io.xlsx_check.

Tracker software, openpyxl, Excel and LibreOffice write sheet XML of one simple form:
``<row r="2"><c r="A2" t="s"><v>0</v></c><c r="B2"><v>1.5</v></c></row>``. For such a sheet
one compiled regular expression over the ``sheetData`` body (no per-cell Python, no parser
callbacks) proves what the element-wise check would conclude: the body is well-formed XML
made only of rows and cells, every cell has an A1 reference inside Excel's grid (at most
two letters and six digits here; rarer references are left to that check), a known type and
a value of that type (a short decimal number, 0 or 1, a shared-string index within the
table). The rest of the part (a few hundred bytes around ``sheetData``) is parsed with
expat. See docs/startup-and-import.md.

:func:`proven_clean` only ever answers True (nothing to refuse) or False (not proven: the
element-wise check runs and reports the first bad cell with its usual message). It never
raises and never refuses a file itself, so every hostile input gets exactly the error it got
before.
"""

from __future__ import annotations

import re
from xml.parsers import expat

_NS = "http://schemas.openxmlformats.org/spreadsheetml/2006/main"
_WS = rb"[ \t\r\n]*+"
# text that needs no XML decoding and cannot end an element or hold a reference
_TEXT = rb"[^<>&\x00-\x08\x0b\x0c\x0e-\x1f]*+"
_NUMBER = rb"[ ]*[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d{1,4})?[ ]*"
_STYLE = rb' s="\d{1,9}"'


def _values(after: bytes, shared: bool) -> bytes:
    """The type attribute (none: a number), ``after`` it (a style or nothing), and a value of
    that type or no value; shared-string cells only if ``shared``."""
    def one(t: bytes, value: bytes) -> bytes:
        return t + after + _WS + rb"(?:>" + value + rb"</c>|/>|></c>)"
    number = rb"<v>(?=[^<]{0,64}</v>)" + _NUMBER + rb"</v>"
    return (rb"(?:" + one(rb' t="n"', number)
            + (rb"|" + one(rb' t="s"', rb"<v>\d{1,12}</v>") if shared else b"")
            + rb"|" + one(rb' t="inlineStr"', rb'<is><t(?: xml:space="preserve")?>' + _TEXT
                          + rb"</t></is>")
            + rb"|" + one(rb' t="b"', rb"<v>[01]</v>")
            + rb"|" + one(rb' t="(?:str|e)"', rb"<v>" + _TEXT + rb"</v>")
            + rb"|" + one(b"", number) + rb")")


# a style before or after the type, never both (a duplicate attribute is malformed XML)
# references of at most two letters and six digits: always inside Excel's grid (ZZ999999)
def _body(shared: bool) -> re.Pattern:
    cell = (rb'<c r="[A-Z]{1,2}[1-9]\d{0,5}"(?:(?:' + _STYLE + rb")?" + _values(b"", shared) + rb"|"
            + _values(_STYLE, shared) + rb")")
    row = (rb'<row r="\d{1,9}"(?: spans="\d{1,5}:\d{1,5}")?(?: s="\d{1,9}")?'
           rb'(?: customFormat="[01]")?(?: ht="[0-9.]{1,12}")?(?: customHeight="[01]")?' + _WS
           + rb"(?:/>|>(?:" + _WS + cell + rb")*+" + _WS + rb"</row>)")
    return re.compile(rb"(?:" + _WS + row + rb")*+" + _WS)


BODY = _body(True)
BODY_WITHOUT_SHARED = _body(False)  # a workbook without a string table: no t="s" cell passes
_SHARED = re.compile(rb'<c r="[A-Z]{1,3}\d+"(?:' + _STYLE + rb')? t="s"(?:' + _STYLE + rb")?" + _WS
                     + rb"><v>(\d+)</v>")
_DECLARATION = re.compile(rb'<\?xml[^>]*encoding=["\']([^"\']*)["\']')


def proven_clean(data: bytes, n_shared: int | None) -> bool:
    """True when the sheet part ``data`` certainly passes every cell check (see the module
    docstring); False when that is not proven here."""
    if not data.isascii():
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            return False
        if b"\xef\xbf\xbe" in data or b"\xef\xbf\xbf" in data:  # U+FFFE, U+FFFF: not XML characters
            return False
    head_end = data.find(b"<sheetData")
    if head_end < 0:
        return False
    decl = _DECLARATION.match(data.lstrip(b"\xef\xbb\xbf"))
    if decl and decl.group(1).lower() not in (b"utf-8", b"utf8"):
        return False
    open_end = data.find(b">", head_end)
    if open_end < 0 or data[open_end - 1:open_end] == b"/":
        return False
    body_end = data.rfind(b"</sheetData>")  # the last: a body holding another is not proven
    if body_end <= open_end:
        return False
    frame = data[:open_end + 1] + data[body_end:]
    if b"<!" in frame:  # (the body's form has none)
        return False  # a DTD, comment or CDATA section: the general check's business
    body = data[open_end + 1:body_end]
    if (BODY_WITHOUT_SHARED if n_shared == 0 else BODY).fullmatch(body) is None:
        return False
    if n_shared and b't="s"' in body:
        indices = _SHARED.findall(body)
        if indices and max(map(int, indices)) >= n_shared:
            return False
    return _frame_ok(frame, head_end, open_end + 1)


def _frame_ok(frame: bytes, sheet_data_at: int, sheet_data_end: int) -> bool:
    """The part with an empty ``sheetData``: well-formed, with that ``sheetData`` a real
    element of the main namespace (so the body's unprefixed rows and cells are too), and no
    other row, cell or value element anywhere for the element-wise check to look at."""
    seen = {"sheetData": None, "other": False}
    checked = {f"{_NS}}}row", f"{_NS}}}c", f"{_NS}}}v"}
    parser = expat.ParserCreate(namespace_separator="}")

    def start(name, _attrs):
        if name in checked:
            seen["other"] = True
        elif name == f"{_NS}}}sheetData" and seen["sheetData"] is None:
            seen["sheetData"] = parser.CurrentByteIndex

    def end(name):
        if name == f"{_NS}}}sheetData" and seen.get("end") is None:
            seen["end"] = parser.CurrentByteIndex

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(frame, True)
    except expat.ExpatError:
        return False
    return (not seen["other"] and seen["sheetData"] == sheet_data_at
            and seen.get("end") == sheet_data_end)
