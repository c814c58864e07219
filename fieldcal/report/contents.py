"""What a report *says*, independent of how it was zipped: the canonical content digest.

openpyxl rewrites zip timestamps and docProps' modified time on every save, so the bytes of
an unchanged workbook are not reproducible. The content digest is computed cell by cell:

    line   = canonical_json([sheet title, cell coordinate, type, value])
    sheet  = sha256 of the sheet's lines, each followed by "\\n", in row-major order
    digest = sha256(canonical_json(["fieldcal-cells/v1", [[title, sheet digest], ...]]))

type is s (text: shared, inline or formula-result string), n (number), b (bool), f (formula,
value "=" + formula), d (ISO date) or e (error); numbers are ``repr(float(v))`` so 5 and 5.0
agree; empty cells are skipped. Sheets are read in workbook order, straight from the XML. Zip
timestamps, docProps and styles are not part of it: a re-zipped file keeps its content
digest, an edited cell changes it (and the digest of its sheet names the sheet).

Before any XML is parsed the zip is bounded (xlsxfile.check_zip). The small parts (workbook,
rels, shared strings) are parsed with defusedxml, the sheets streamed with expat with every
DTD and entity declaration refused, as defusedxml does.
"""

from __future__ import annotations

import hashlib
import json.encoder
import zipfile
from dataclasses import dataclass, field
from xml.parsers import expat

from fieldcal.cellref import a1
from fieldcal.errors import InputError
from fieldcal.report.xlsxfile import check_zip, defused, file_sha256, read_cells  # noqa: F401
from fieldcal.store.audit import canonical_json

ALGORITHM = "fieldcal-cells/v1"


@dataclass(frozen=True)
class Content:
    sha256: str
    sheets: dict[str, str]                        # title -> sheet digest, in workbook order
    signature_fields: dict[str, str] = field(default_factory=dict)  # label -> value
    # the signatures the Signature sheet shows: (meaning, printed name, signer id, key id, signed at)
    signature_rows: tuple = ()


@dataclass(frozen=True)
class SignatureSheet:
    """What the Signature sheet says, as Content has it, without the digest."""
    signature_fields: dict[str, str] = field(default_factory=dict)  # label -> value
    signature_rows: tuple = ()


def content_digest(path) -> Content:
    """The canonical content digest of the workbook at ``path`` (see module docstring).

    Streams the sheet XML with expat, DTDs refused (no openpyxl: fast on 10,000 rows)."""
    return _read(path, None)


def signature_sheet(path) -> SignatureSheet:
    """Only the Signature sheet's fields and table of signatures, the other sheets not read:
    for a file whose bytes are the signed ones, whose digest is then not needed (``fieldcal
    verify``). The same bounds, parser and values as content_digest (a workbook without a
    Signature sheet: empty)."""
    c = _read(path, "Signature")
    return SignatureSheet(c.signature_fields, c.signature_rows)


def _read(path, only: str | None) -> Content:
    check_zip(path)
    defused()
    try:
        with zipfile.ZipFile(path) as zf:
            return _digest_zip(zf, only)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - malformed XML, missing parts, bad numbers
        raise InputError(f"cannot read the workbook: {type(exc).__name__}: {exc}",
                         context=str(path)) from None


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _parse(zf: zipfile.ZipFile, name: str):
    import defusedxml.ElementTree as DET

    with zf.open(name) as fh:
        return DET.parse(fh).getroot()


def _part(base: str, target: str) -> str:
    if target.startswith("/"):
        return target.lstrip("/")
    parts = (base.rsplit("/", 1)[0] + "/" + target).split("/")
    out: list[str] = []
    for p in parts:
        if p == "..":
            out.pop()
        elif p not in ("", "."):
            out.append(p)
    return "/".join(out)


def _sheets_and_strings(zf: zipfile.ZipFile) -> tuple[list[tuple[str, str]], list[str]]:
    rels = {}
    strings_part = None
    for rel in _parse(zf, "xl/_rels/workbook.xml.rels"):
        target = _part("xl/workbook.xml", rel.get("Target", ""))
        rels[rel.get("Id")] = target
        if rel.get("Type", "").endswith("/sharedStrings"):
            strings_part = target
    sheets = []
    for el in _parse(zf, "xl/workbook.xml").iter():
        if _local(el.tag) == "sheet":
            rid = next((v for k, v in el.attrib.items() if _local(k) == "id"), None)
            if rid in rels:
                sheets.append((el.get("name", ""), rels[rid]))
    strings: list[str] = []
    if strings_part and strings_part in zf.namelist():
        for si in _parse(zf, strings_part):
            strings.append(_text_of(si))
    return sheets, strings


def _text_of(el) -> str:
    """The text of an <si> or <is>: its <t>, or its runs' <t>s (phonetic runs left out)."""
    out = []
    for child in el:
        tag = _local(child.tag)
        if tag == "t":
            out.append(child.text or "")
        elif tag == "r":
            out.extend(t.text or "" for t in child if _local(t.tag) == "t")
    return "".join(out)


def _col(ref: str) -> int:
    n = 0
    for ch in ref:
        if ch.isalpha():
            n = n * 26 + ord(ch.upper()) - 64
        else:
            break
    return n


_js = json.encoder.encode_basestring  # the C string encoder json.dumps(ensure_ascii=False) uses


def _no_dtd(*_args):
    raise ValueError("the XML has a DTD or entity declaration (refused, as defusedxml does)")


class CellSink:
    """The digest of one sheet, fed cell by cell in row-major order: by the scanner that
    reads a saved workbook, and by the report writer as it writes (docs/report.md: both
    ways give the same digest, which a test checks). It also keeps what the Signature
    sheet says: its label/value pairs and its cells (for the table of signatures)."""

    def __init__(self, title: str) -> None:
        self.title = title
        self.title_js = _js(title)
        self.h = hashlib.sha256()
        self.sig: dict[str, str] | None = {} if title == "Signature" else None
        self.cells: dict[int, dict[int, str]] = {}  # Signature sheet: row -> col -> text
        self._row, self._first = 0, None

    def add(self, row: int, col: int, typ: str, val) -> None:
        """One cell: typ s/n/b/f/d/e and its value as the digest reads it (a number as
        ``repr(float(text))`` of the text stored in the file)."""
        # == json.dumps([title, coord, type, value], separators=(",", ":"),
        #               ensure_ascii=False), built without the generic encoder
        js = ("true" if val else "false") if val is True or val is False else _js(val)
        self.h.update(f'[{self.title_js},"{a1(row, col)}","{typ}",{js}]\n'.encode())
        if self.sig is not None:
            if row != self._row:
                self._row, self._first = row, None
            self.cells.setdefault(row, {})[col] = str(val)
            if col == 1 and typ == "s":
                self._first = val
            elif col == 2 and self._first is not None:
                self.sig.setdefault(self._first, str(val))


    def add_row(self, row: int, cells: list[tuple[str, int, str, str]]) -> None:
        """The cells of one row, in column order, as (A1 reference, column, typ, value) with
        a text value: the digest of as many :meth:`add` calls, its lines hashed together."""
        if self.sig is not None:  # the Signature sheet keeps its cells too: one at a time
            for _ref, col, typ, val in cells:
                self.add(row, col, typ, val)
            return
        t = self.title_js
        self.h.update("".join([f'[{t},"{ref}","{typ}",{_js(val)}]\n' for ref, _c, typ, val in cells]).encode())


def content_of(sinks: list[CellSink]) -> Content:
    """The Content of a workbook whose sheets, in workbook order, were fed to ``sinks``."""
    sheets = {s.title: s.h.hexdigest() for s in sinks}
    sig: dict[str, str] = {}
    rows: tuple = ()
    for s in sinks:
        if s.sig is not None:
            sig, rows = s.sig, _signature_rows(s.cells)
    top = canonical_json([ALGORITHM, [[t, d] for t, d in sheets.items()]])
    return Content(hashlib.sha256(top.encode("utf-8")).hexdigest(), sheets, sig, rows)


class _SheetScanner:
    """Streams one sheet's XML (expat, no DTD allowed) into a CellSink."""

    def __init__(self, sink: CellSink, strings: list[str]) -> None:
        self.sink, self.strings = sink, strings
        self.row = self.col = 0
        self.cell = None          # [t, v, f, inline, in_t]
        self.buf: list[str] = []
        self.grab = False

    def start(self, tag, attrs):
        if ":" in tag:  # a prefixed element (x:c): namespaces are not expanded
            tag = tag.rsplit(":", 1)[1]
        if tag == "c":
            ref = attrs.get("r")
            self.col = _col(ref) if ref else self.col + 1
            self.cell = {"t": attrs.get("t", "n")}
        elif tag == "row":
            self.row = int(attrs.get("r") or self.row + 1)
            self.col = 0
        elif self.cell is not None:
            if tag in ("v", "f", "t"):
                self.grab, self.buf = True, []
                if tag == "f":
                    self.cell["f_si"] = attrs.get("si", "")
            elif tag == "rPh":
                self.cell["rph"] = True

    def data(self, text):
        if self.grab:
            self.buf.append(text)

    def end(self, tag):
        if ":" in tag:
            tag = tag.rsplit(":", 1)[1]
        cell = self.cell
        if cell is None:
            return
        if tag in ("v", "f", "t"):
            text = "".join(self.buf)
            self.grab = False
            if tag == "t":
                if not cell.get("rph"):
                    cell["is"] = cell.get("is", "") + text
            else:
                cell[tag] = text
        elif tag == "rPh":
            cell["rph"] = False
        elif tag == "c":
            self.cell = None
            got = _value(cell, self.strings)
            if got is not None:
                self.sink.add(self.row, self.col, got[0], got[1])


def _value(cell: dict, strings: list[str]):
    """(type, value) of a scanned cell, or None when it holds nothing."""
    t = cell["t"]
    if "f" in cell:
        return "f", "=" + (cell["f"] or f"shared:{cell.get('f_si', '')}")
    if t == "inlineStr":
        return ("s", cell["is"]) if "is" in cell else None
    v = cell.get("v")
    if v is None:
        return None
    if t == "s":
        return "s", strings[int(v)]
    if t == "b":
        return "b", v.strip() in ("1", "true")
    if t in ("e", "str", "d"):
        return ("e" if t == "e" else "s" if t == "str" else "d"), v
    return "n", repr(float(v))


def _digest_zip(zf: zipfile.ZipFile, only: str | None = None) -> Content:
    """Every sheet's digest; with ``only``, just that sheet (the digest is then partial)."""
    sheets_list, strings = _sheets_and_strings(zf)
    sinks = []
    for title, part in sheets_list:
        if only is not None and title != only:
            continue
        sink = CellSink(title)
        sc = _SheetScanner(sink, strings)
        p = expat.ParserCreate()
        p.StartDoctypeDeclHandler = _no_dtd
        p.EntityDeclHandler = _no_dtd
        p.ExternalEntityRefHandler = _no_dtd
        p.buffer_text = True
        p.StartElementHandler, p.EndElementHandler = sc.start, sc.end
        p.CharacterDataHandler = sc.data
        with zf.open(part) as fh:
            p.ParseFile(fh)
        sinks.append(sink)
    return content_of(sinks)


SIGNATURE_HEADER = ("Meaning", "Printed name", "Signer id", "Key id", "Signed at (UTC)")


def _signature_rows(cells: dict) -> tuple:
    """The rows under the Signature sheet's table of signatures (header SIGNATURE_HEADER)."""
    out = []
    start = next((r for r in sorted(cells)
                  if tuple(cells[r].get(c, "") for c in range(1, 6)) == SIGNATURE_HEADER), None)
    if start is None:
        return ()
    r = start + 1
    while r in cells and all(cells[r].get(c) for c in range(1, 6)):
        out.append(tuple(cells[r][c] for c in range(1, 6)))
        r += 1
    return tuple(out)


def changed_sheets(signed: dict, now: dict) -> list[str]:
    """Sheet titles whose digest differs (added, removed or edited), in a stable order."""
    signed = signed if isinstance(signed, dict) else {}
    out = [t for t in now if signed.get(t) != now[t]]
    return out + [t for t in signed if t not in now]
