"""Shared text handling for the importers: decoding, lines, cells and numbers.

Every importer reads the file bytes once (:func:`load`), keeps them for the store, and
splits the decoded text into data rows. Numbers are converted a column at a time with
numpy; a column that fails the fast path is re-checked cell by cell so the error names the
exact ``file:line:col`` and the text found there.
"""

from __future__ import annotations

import csv
import hashlib
import math
import re
from dataclasses import dataclass, field

import numpy as np

from fieldcal.errors import FormatError, InputError
from fieldcal.fileio import read_input

COMMENT_PREFIXES = ("//", "#", ";", "%")
MAX_TEXT_BYTES = 2_000_000_000

_NUM = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_NUM_COMMA = r"[+-]?(?:\d+(?:,\d*)?|,\d+)(?:[eE][+-]?\d+)?"
_NUM_THOUSANDS = r"[+-]?\d{1,3}(?:,\d{3})+(?:\.\d*)?(?:[eE][+-]?\d+)?"
_CELL = {
    "point": re.compile(rf"[ \t]*{_NUM}[ \t]*"),
    "comma": re.compile(rf"[ \t]*{_NUM_COMMA}[ \t]*"),
    "thousands": re.compile(rf"[ \t]*(?:{_NUM}|{_NUM_THOUSANDS})[ \t]*"),
}


@dataclass
class TextFile:
    """One export read once: the bytes bit-exact, their SHA-256 and the decoded text.

    ``text`` has its line endings normalised to ``\\n`` and no BOM; ``line(n)`` is 1-based.
    """

    path: str
    raw: bytes
    sha256: str
    text: str
    encoding: str
    _starts: list[int] | None = field(default=None, repr=False)

    @property
    def name(self) -> str:
        return self.path

    def line(self, number: int) -> str:
        if self._starts is None:
            self._starts = [0] + [m.end() for m in re.finditer("\n", self.text)]
        start = self._starts[number - 1]
        end = self.text.find("\n", start)
        return self.text[start:] if end < 0 else self.text[start:end]


def read_bytes(path: str) -> bytes:
    """The file's bytes, with a clear error for a missing, unreadable, special or huge file."""

    return read_input(path, MAX_TEXT_BYTES)


def decode(path: str, raw: bytes) -> TextFile:
    """Decode UTF-8 (with or without BOM), falling back to Latin-1; normalise CR/CRLF.

    Line ends are normalised on the bytes (a CR byte is a CR in both encodings) and ASCII is
    decoded as such: the same text as decoding first, at a fraction of the cost."""
    sha = hashlib.sha256(raw).hexdigest()
    if b"\x00" in raw:
        raise FormatError("binary data (NUL bytes) in a text export", context=str(path),
                          hint="is this the right file? use --format xlsx for workbooks")
    body = _unix_line_ends(raw) if b"\r" in raw else raw
    if body.isascii():
        text, enc = body.decode("ascii"), "utf-8"
    else:
        try:
            text, enc = body.decode("utf-8-sig"), "utf-8"
        except UnicodeDecodeError:
            text, enc = body.decode("latin-1"), "latin-1"
    return TextFile(str(path), raw, sha, text, enc)


def _unix_line_ends(raw: bytes) -> bytes:
    """``raw`` with CRLF and lone CR as LF."""
    b = np.frombuffer(raw, dtype=np.uint8)
    cr = np.flatnonzero(b == 13)
    if cr[-1] + 1 < len(b) and (b[cr + 1] == 10).all():  # CRLF only (the usual case): drop the CRs
        return raw.translate(None, b"\r")
    return raw.replace(b"\r\n", b"\n").replace(b"\r", b"\n")


def load(path: str) -> TextFile:
    return decode(path, read_bytes(path))


def is_comment(line: str) -> bool:
    s = line.lstrip()
    return not s or s.startswith(COMMENT_PREFIXES)


def data_lines(tf: TextFile, start: int = 1):
    """Yield ``(line_number, line)`` for non-blank, non-comment lines from line ``start``."""
    for n, line in enumerate(iter_lines(tf.text), 1):
        if n >= start and not is_comment(line):
            yield n, line


def iter_lines(text: str):
    """The lines of ``text`` one at a time (a reader that needs the first lines of a big file
    does not split all of it)."""
    pos = 0
    while True:
        end = text.find("\n", pos)
        if end < 0:
            yield text[pos:]
            return
        yield text[pos:end]
        pos = end + 1


def split_cells(line: str, sep: str | None) -> list[str]:
    """Cells of one line; ``sep=None`` splits on runs of whitespace. A line with double quotes
    (as spreadsheets write a cell holding the separator) is split by the csv rules."""
    if sep is None:
        return line.split()
    if '"' in line and len(sep) == 1:

        try:
            return next(csv.reader([line], delimiter=sep, skipinitialspace=True, strict=True))
        except (csv.Error, StopIteration):
            return line.split(sep)
    return line.split(sep)


def cell_at(line: str, sep: str | None, index: int) -> tuple[int, str]:
    """1-based column (cell number) and stripped text of cell ``index`` in ``line``."""
    cells = split_cells(line, sep)
    return index + 1, (cells[index].strip() if index < len(cells) else "")


def parse_column(cells: list[str], what: str, where, *, decimal: str = "point",
                 optional: bool = False, plain: bool = False) -> np.ndarray:
    """Convert one column of number cells to float, all or nothing.

    cells   : the raw cell texts, one per row
    what    : the field name used in the message (``'y'``)
    where   : callable ``row_index -> context string`` (``file:line:col``) for errors
    decimal : ``point``, ``comma`` (decimal comma) or ``thousands`` (``2,698.6984``)
    optional: blank cells become NaN instead of an error
    plain   : the caller checked that the cells' text is ASCII without '_' (the chunk they
              came from), so a point-decimal column needs no joined copy for that test
    Returns (N,) float.
    """
    if not cells:
        return np.zeros(0)
    if plain and decimal == "point":
        try:
            values = np.array(cells, dtype=float)
            if np.isfinite(values).all():
                return values
        except ValueError:
            pass
        return _parse_slow(cells, what, where, decimal, optional)
    joined = "\n".join(cells)
    fast = joined.isascii() and "_" not in joined
    if decimal == "comma":
        fast = fast and "." not in joined
        joined = joined.replace(",", ".")
    elif decimal == "thousands" and fast and "," in joined:
        fast = _thousands_ok(joined)
        joined = joined.replace(",", "") if fast else joined
    if fast:
        try:
            values = np.array(joined.split("\n") if decimal != "point" else cells, dtype=float)
            if np.isfinite(values).all():
                return values
        except ValueError:
            pass
    return _parse_slow(cells, what, where, decimal, optional)


def _thousands_ok(joined: str) -> bool:
    """Whether every comma in the (ASCII) column text is a thousands separator: 1-3 digits
    before it with no '.' or exponent in front, exactly 3 digits after. Vectorised so a FARO
    column costs one pass, not a regex per cell; a False sends the column to the cell-by-cell
    check, which names the bad cell."""
    b = np.frombuffer(b"\n\n\n\n" + joined.encode("ascii") + b"\n\n\n\n\n", dtype=np.uint8)
    digit = (b >= 48) & (b <= 57)
    c = np.flatnonzero(b == 44)
    after = digit[c + 1] & digit[c + 2] & digit[c + 3] & ~digit[c + 4]
    d1, d2, d3 = digit[c - 1], digit[c - 1] & digit[c - 2], digit[c - 1] & digit[c - 2] & digit[c - 3]
    if not (after.all() and d1.all() and not (d3 & digit[c - 4]).any()):
        return False
    before = b[c - 1 - d1.astype(np.int64) - d2 - d3]  # the character in front of the digit group
    pre = b[c - 2 - d1.astype(np.int64) - d2 - d3]
    exp = np.isin(pre, (101, 69)) & np.isin(before, (43, 45))  # e+ e- E+ E-
    return not (np.isin(before, (46, 101, 69)) | exp).any()  # '.', 'e', 'E'


def is_number(cell: str, decimal: str = "point") -> bool:
    """Whether ``cell`` reads as a number under the ``decimal`` rule of :func:`parse_column`."""
    return _CELL[decimal].fullmatch(cell) is not None


def parse_number(cell: str, what: str, where: str, decimal: str = "point") -> float:
    """One number cell (the rules of :func:`parse_column`); errors name ``where``."""
    s = cell.strip()
    if not _CELL[decimal].fullmatch(cell):
        found = repr(s) if s else "an empty cell"
        raise FormatError(f"expected a number for '{what}', found {found}", context=where,
                          hint=_number_hint(s, decimal))
    if decimal == "comma":
        s = s.replace(",", ".")
    elif decimal == "thousands":
        s = s.replace(",", "")
    v = float(s)
    if not math.isfinite(v):
        raise FormatError(f"expected a finite number for '{what}', found {s!r}", context=where,
                          hint="the value overflows a double; check the cell")
    return v


def _parse_slow(cells, what, where, decimal, optional) -> np.ndarray:
    out = np.empty(len(cells))
    for i, cell in enumerate(cells):
        if optional and not cell.strip():
            out[i] = np.nan
            continue
        out[i] = parse_number(cell, what, where(i), decimal)
    return out


def _number_hint(s: str, decimal: str) -> str:
    if "," in s and decimal == "point":
        return ("thousands separators are read only in FARO CAM2 files; a decimal comma only with ';', TAB or "
                "space separators, used throughout the file or set by 'decimal: comma' in the profile")
    return "fix the cell or map the columns with --columns"


def choose_decimal(cells: list[str], sep: str | None, wanted: str, context: str) -> str:
    """The decimal mark of a file's numbers: as wanted (point | comma), or for ``auto`` a comma
    only when the separator is not one and the cells show ``digit,digit`` and no ``.``."""
    if wanted == "comma" and sep == ",":
        raise InputError("a decimal comma cannot be read from a comma-separated file", context=context)
    if wanted != "auto":
        return wanted
    if sep == ",":
        return "point"
    joined = "".join(cells)
    return "comma" if re.search(r"\d,\d", joined) and "." not in joined else "point"
