"""Normalised point tables written by fieldcal: ``name,x,y,z`` in mm.

Names that came from a file are data: a name beginning with ``=``, ``+``, ``-``, ``@``, TAB
or CR gets a leading ``'`` (OWASP CSV injection) so a spreadsheet never runs it as a formula.
The file is written to a temporary file in the same folder, fsynced, then renamed.
"""

from __future__ import annotations

import csv
import io

import numpy as np

from fieldcal.fileio import atomic_write

FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")


def safe_cell(text: str) -> str:
    """``text`` with the OWASP prefix when a spreadsheet would read it as a formula."""
    return "'" + text if text.startswith(FORMULA_PREFIXES) else text


def _text_column(cells) -> list[str]:
    """Text cells as CSV fields: OWASP prefix where needed, quoted by the csv rules where they
    hold a separator, quote or line end. Checked on the bytes of the joined column first, so a
    plain column (the usual case) costs no per-cell work."""
    cells = list(cells)
    buf = np.frombuffer(("\n".join(cells) + "\n").encode("utf-8"), dtype=np.uint8)
    ends = np.flatnonzero(buf == 10)
    if len(ends) == len(cells) and not _special(buf, ends):
        return cells
    return _csv_fields(cells)


def _special(buf: np.ndarray, ends: np.ndarray) -> bool:
    """Whether some of the cells ``buf`` holds (each ended by ``ends``, a line end) must be
    quoted or prefixed."""
    starts = np.empty_like(ends)
    starts[:1] = 0
    np.add(ends[:-1], 1, out=starts[1:])
    return bool(_SPECIAL[buf].any() or _FORMULA[buf[starts]].any())


def _csv_fields(cells: list[str]) -> list[str]:
    """Each cell as the csv module writes it, with the OWASP prefix where needed."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    out = []
    for c in cells:
        if not c:
            out.append("")  # as the csv module writes an empty field in a row of several
            continue
        buf.seek(0)
        buf.truncate()
        w.writerow([safe_cell(c)])
        out.append(buf.getvalue()[:-1])
    return out


def points_csv(names, xyz_mm, rounds=None, stations=None) -> str:
    """CSV text ``name,x,y,z`` (plus ``station,round`` when given), mm, full precision
    (``repr`` of each double: the shortest text that reads back to the same value)."""
    return points_csv_bytes(names, xyz_mm, rounds, stations).decode("utf-8")


def points_csv_bytes(names, xyz_mm, rounds=None, stations=None) -> bytes:
    """:func:`points_csv` as UTF-8 bytes."""
    out = io.BytesIO()
    _write(out.write, names, xyz_mm, rounds, stations)
    return out.getvalue()


def _write(write, names, xyz_mm, rounds=None, stations=None) -> None:
    """Hand the CSV bytes to ``write`` a block of BLOCK_ROWS rows at a time (the byte matrices
    of a block stay small, and no copy of the whole text is made).

    A block is one byte matrix when every coordinate column of it is made of short decimals
    (below); else a column at a time from Python floats (not a row list of numpy scalars),
    which costs about as much as the csv module's own loop."""
    xyz = np.asarray(xyz_mm, dtype=float).reshape(-1, 3)
    head = "name,x,y,z" + (",station,round" if rounds is not None else "")
    texts = [names if isinstance(names, (list, tuple)) else list(names)]
    if rounds is not None:
        texts += [stations if isinstance(stations, (list, tuple)) else list(stations),
                  np.asarray(rounds, dtype=np.int64)]
    write((head + "\n").encode("utf-8"))
    for a in range(0, len(texts[0]), BLOCK_ROWS):
        b = a + BLOCK_ROWS
        cols = [t[a:b] for t in texts[:2]] + ([list(map(str, texts[2][a:b].tolist()))] if len(texts) > 2 else [])
        write(_block(cols, xyz[a:b]))


BLOCK_ROWS = 50_000  # (not a power of two: the transposed pass of _rows would thrash the cache)


def _block(texts: list[list[str]], xyz: np.ndarray):
    """The bytes of one block of rows (an array of bytes, or bytes). ``texts``: names, and
    stations and rounds when given; the rounds (integers written by str) are fields as they are,
    never prefixed or quoted."""
    fields = [_text_field(texts[0])] + [_number_field(c) for c in xyz.T] + \
        [_text_field(t) for t in texts[1:2]] + [_text_field(t, True) for t in texts[2:]]
    if all(f is not None for f in fields):
        return _rows(fields, len(xyz))
    cols = [_text_column(t) for t in texts[:1]] + [list(map(repr, c)) for c in xyz.T.tolist()] + \
        [_text_column(t) for t in texts[1:2]] + list(texts[2:])
    return ("\n".join(map(",".join, zip(*cols))) + "\n").encode("utf-8")


_P10 = 10 ** np.arange(19, dtype=np.int64)
_F10 = 10.0 ** np.arange(19)
MAX_FIELD_BYTES = 256


def _number_field(col: np.ndarray):
    """``(width, fill)`` for ``repr(float(v))`` of every value, or None when some value is not
    a short decimal in repr's fixed notation; ``fill(chars, valid)`` writes the text into two
    (width, n) arrays, the bytes and which of them are part of it.

    A double x that equals m / 10**k for an integer m < 10**15 (the smallest such k): then m/10**k
    is a decimal of at most 15 significant digits that reads back as x, and so, as no two such
    decimals read as the same double (DBL_DIG = 15), it is the shortest one, the digits repr
    writes. repr writes them in fixed notation for 1e-4 <= |x| < 1e16: integer part, '.',
    the k decimals (or '0'). The column is scaled by one power of ten that makes every value a
    whole number below 10**15; each value's own k is then where its trailing zeros begin.
    ``tests/test_io_bulk.py`` compares with repr."""
    a = np.abs(col)
    if not (((a >= 1e-4) & (a < 1e15)) | (a == 0)).all():  # (NaN and inf fail too)
        return None
    places = _places(a[:1000], 0)
    places = None if places is None else _places(a, places)
    if places is None:
        return None
    # the rounding is exact to +-0.25 where the decimal exists (below 10**15), and the division
    # back is correctly rounded: equality means m / 10**places reads as the value
    digits_left = np.rint(a * _F10[places]).astype(np.int64)
    width_int = len(str(int(digits_left.max() // _P10[places])))
    return 1 + width_int + 1 + max(places, 1), lambda chars, valid: _fill_number(
        chars, valid, col, digits_left, places, width_int)


def _fill_number(chars, valid, col, digits_left, places: int, width_int: int) -> None:
    """Write the text of :func:`_number_field` into ``chars`` and ``valid`` (width, n)."""
    n = len(col)
    chars[0] = 45
    valid[0] = np.signbit(col)
    dot = 1 + width_int
    chars[dot] = 46
    valid[dot] = True
    if places == 0:
        chars[dot + 1] = 48
        valid[dot + 1] = True
    seen = np.zeros(n, dtype=bool)
    for j in range(places):  # the decimals, last first: valid from the last non-zero one on
        rest = digits_left // 10
        d = digits_left - rest * 10
        digits_left = rest
        chars[dot + places - j] = d + 48
        seen |= d != 0
        valid[dot + places - j] = seen if j < places - 1 else True
    for j in range(width_int):  # the integer part, units first: valid up to its first digit
        rest = digits_left // 10
        chars[dot - 1 - j] = digits_left - rest * 10 + 48
        valid[dot - 1 - j] = (digits_left > 0) if j else True
        digits_left = rest


def _places(a: np.ndarray, start: int) -> int | None:
    """The least number of decimals (from ``start``) that writes every value of ``a`` exactly
    as a whole number below 10**15 over a power of ten, or None."""
    for places in range(start, len(_F10)):
        y = np.rint(a * _F10[places])
        if ((y < 1e15) & (y / _F10[places] == a)).all():
            return places
    return None


_SPECIAL = np.zeros(256, dtype=bool)
_SPECIAL[[ord(c) for c in ',"\r\t']] = True  # a field with one of these is quoted
_FORMULA = np.zeros(256, dtype=bool)
_FORMULA[[ord(c) for c in FORMULA_PREFIXES]] = True  # a field beginning with one is prefixed


def _text_field(cells: list[str], prepared: bool = False):
    """``(width, fill)`` (as :func:`_number_field`) for the UTF-8 bytes of each cell as a CSV
    field, or None for a field with a line end (quoted) or longer than MAX_FIELD_BYTES.
    Plain cells (the usual case) are their own fields, told from the bytes of the whole
    column; otherwise the cells are made fields by the csv module first (:func:`_text_column`)."""
    buf = np.frombuffer(("\n".join(cells) + "\n").encode("utf-8"), dtype=np.uint8)
    ends = np.flatnonzero(buf == 10)
    if len(ends) != len(cells):
        return None if prepared else _text_field(_csv_fields(cells), True)
    if not prepared and _special(buf, ends):
        return _text_field(_csv_fields(cells), True)
    starts = np.empty_like(ends)
    starts[:1] = 0
    np.add(ends[:-1], 1, out=starts[1:])
    lengths = ends - starts
    width = max(int(lengths.max()), 1)
    if width > MAX_FIELD_BYTES:
        return None
    padded = np.concatenate([buf, np.zeros(width, dtype=np.uint8)])
    cols = np.arange(width)

    def fill(chars, valid):
        np.take(padded, cols[:, None] + starts, out=chars)
        np.less(cols[:, None], lengths, out=valid)
    return width, fill


def _rows(fields, n: int) -> np.ndarray:
    """The CSV lines of ``fields`` (separated by ',', each line ended by '\n'), as an array of
    bytes: one byte matrix, a column per line (each field fills whole rows), and one pass over
    its transpose that keeps the bytes that are part of the text."""
    total = sum(width + 1 for width, _ in fields)
    chars = np.empty((total, n), dtype=np.uint8)
    valid = np.empty((total, n), dtype=bool)
    at = 0
    for width, fill in fields:
        fill(chars[at:at + width], valid[at:at + width])
        at += width
        chars[at] = 44
        valid[at] = True
        at += 1
    chars[-1] = 10
    return chars.T[valid.T]


def write_points_csv(path: str, names, xyz_mm, rounds=None, stations=None) -> None:
    """:func:`points_csv` written to ``path`` (atomically), a block at a time."""
    atomic_write(path, lambda fh: _write(fh.write, names, xyz_mm, rounds, stations))
