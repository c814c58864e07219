"""Bulk reading of delimited text at the byte level: cell bounds of a uniform chunk and number
columns written with a fixed number of decimals (docs/startup-and-import.md).

Tracker exports write each coordinate column with the same number of decimals (``%.4f``,
``%,.4f`` in FARO CAM2, a decimal comma in Metrolog). Such a column is checked and converted
here as a 2-D array of its bytes, right-aligned: the mark at the same place in every row, digits
after it, ``[ \\t]*[+-]?digits`` before it (thousands groups where allowed). The value is the
integer of all its digits divided by ``10**decimals``: both exact doubles, so the one correctly
rounded division gives exactly ``float(text)``. Anything else (an exponent, decimals that vary,
more than 15 digits, a blank, a character out of place) returns None and the caller uses the
per-cell rules of fieldcal/io/text.py, which name the bad cell: this module never decides that a
cell is wrong, only that it is plainly right.
"""

from __future__ import annotations

import numpy as np

MAX_WIDTH = 32
MAX_DIGITS = 15  # an integer of 15 digits and its partial sums are exact doubles (< 2**53)
_PAD = 32
_POW10 = 10.0 ** np.arange(64)  # exact up to 10**22; larger ones only weigh empty places


def cell_bounds(buf: np.ndarray, sep: int, rows: int, width: int):
    """``(starts, ends)``, each (rows, width), of the cells of ``buf`` (the chunk's bytes with a
    final ``\\n``) when every line holds exactly ``width`` cells, else None."""
    ends = np.flatnonzero((buf == sep) | (buf == 10))
    if len(ends) != rows * width:
        return None
    ends = ends.reshape(rows, width)
    if not (buf[ends[:, -1]] == 10).all():
        return None
    starts = np.empty(rows * width, dtype=ends.dtype)
    starts[0] = 0
    np.add(ends.ravel()[:-1], 1, out=starts[1:])
    starts = starts.reshape(rows, width)
    return starts, ends


def text_column(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> list[str]:
    """The cells ``buf[starts[i]:ends[i]]`` (ASCII) as strings, gathered into one buffer and
    split once (cheaper than a slice per cell)."""
    if len(starts) == 0:
        return []
    lengths = ends - starts + 1  # each cell with the byte after it, which becomes "\n"
    offsets = np.cumsum(lengths) - lengths
    out = buf[np.arange(int(lengths.sum())) + np.repeat(starts - offsets, lengths)]
    out[offsets + lengths - 1] = 10
    return out[:-1].tobytes().decode("ascii").split("\n")


_SPACE = np.zeros(256, dtype=bool)
_SPACE[[9, 10, 11, 12, 13, 28, 29, 30, 31, 32]] = True  # what str.strip() strips of ASCII text
MAX_STRIP = 8


def stripped(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    """``(starts, ends)`` of the cells with what ``str.strip()`` strips (ASCII whitespace)
    cut from both sides, one place per pass over the column; None when some cell has more
    than MAX_STRIP such characters at an end (then ``str.strip`` per cell)."""
    starts = starts.copy()
    ends = ends.copy()
    for _ in range(MAX_STRIP + 1):
        lead = _SPACE[buf[starts]]
        lead &= starts < ends
        if not lead.any():
            break
        starts += lead
    else:
        return None
    for _ in range(MAX_STRIP + 1):
        trail = _SPACE[buf[ends - 1]]
        trail &= starts < ends
        if not trail.any():
            return starts, ends
        ends -= trail
    return None


def same_text(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> bool:
    """Whether every cell ``buf[starts[i]:ends[i]]`` holds the same bytes (a station column
    of one instrument position: one string for all, not one per row)."""
    width = int(ends[0] - starts[0])
    if not ((ends - starts) == width).all():
        return False
    if width == 0:
        return True
    if width > MAX_WIDTH:
        rows = np.lib.stride_tricks.sliding_window_view(buf, width)[starts]
        return bool((rows == rows[0]).all())
    wide = -(-width // 8) * 8  # each cell as one fixed-size element (as _right_aligned)
    if int(starts.max()) + wide > len(buf):
        buf = np.concatenate((buf, np.zeros(wide, dtype=np.uint8)))
    windows = np.ndarray((len(buf) - wide + 1,), dtype=f"V{wide}", buffer=buf, strides=(1,))
    rows = windows[starts].view(np.uint8).reshape(len(starts), wide)[:, :width]
    return bool((rows == rows[0]).all())


def _right_aligned(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, width: int) -> np.ndarray:
    """(width, n) bytes: column i is cell i right-aligned, padded with spaces on the left
    (the ``wide`` bytes before each cell's end taken as one element of a window over the
    bytes, one fixed-size copy per cell, then transposed)."""
    wide = -(-width // 8) * 8
    padded = np.concatenate((np.full(wide, _PAD, dtype=np.uint8), buf))
    windows = np.ndarray((len(padded) - wide + 1,), dtype=f"V{wide}", buffer=padded, strides=(1,))
    out = windows[ends].view(np.uint8).reshape(len(ends), wide)[:, wide - width:].T.copy()
    lengths = (ends - starts).astype(np.uint8)  # (<= MAX_WIDTH: bytes compute fastest)
    k = width - int(lengths.min())  # the places some cell does not reach: there, the pad
    if k:
        short = lengths < np.arange(width, width - k, -1, dtype=np.uint8)[:, None]
        block = out[:k]
        block -= (block - np.uint8(_PAD)) * short  # (arithmetic on bytes: no masked write)
    return out


def column(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, decimal: str) -> np.ndarray | None:
    """The numbers of one column (cells ``buf[starts[i]:ends[i]]``) as float, or None when a
    cell is not in the fixed-decimals form (then the per-cell rules decide)."""
    n = len(starts)
    if n == 0:
        return None
    width = int((ends - starts).max())
    if width == 0 or width > MAX_WIDTH:
        return None
    cells = _right_aligned(buf, starts, ends, width)
    last = cells[-1]
    if ((last == 32) | (last == 9)).any():  # trailing spaces (padded cells): cut them and look again
        nonpad = (cells != 32) & (cells != 9)
        if not nonpad.any(axis=0).all():
            return None  # a blank cell
        ends = ends - np.argmax(nonpad[::-1], axis=0)
        width = int((ends - starts).max())
        cells = _right_aligned(buf, starts, ends, width)
    # the checks are on masks of the bytes (comparisons: many times cheaper than a table look-up)
    mark = 44 if decimal == "comma" else 46
    where = np.flatnonzero(cells[:, 0] == mark)
    if len(where) > 1:
        return None
    q = width - 1 - int(where[0]) if len(where) else -1  # decimals; -1: no mark (integers)
    left = width - 1 - q if q >= 0 else width  # the integer part: rows [0, left)
    digits = cells - 48
    isdigit = digits < 10
    if q > 0 and not isdigit[left + 1:].all():
        return None
    if q >= 0 and not (cells[left] == mark).all():
        return None
    head = cells[:left]
    # the integer part: pad* sign? digit+, thousands commas between digits: the allowed
    # neighbours are pad -> pad|sign|digit, sign -> digit, digit -> digit|comma, comma -> digit
    # (the mark or the end follows the last)
    dig = isdigit[:left]
    pad = (head == 32) | (head == 9)
    comma = head == 44
    has_comma = bool(comma.any())
    if has_comma and (decimal != "thousands" or comma[0].any()):
        return None
    if left:
        if not (pad | dig | comma | (head == 45) | (head == 43)).all():
            return None
        if left > 1:
            bad = ~(pad[:-1] | dig[1:])
            if has_comma:
                bad &= ~(dig[:-1] & comma[1:])
                bad |= pad[:-1] & comma[1:]
            if bad.any():
                return None
        if q <= 0 and not dig[-1].all():
            return None  # the last place before the mark (or the end) must be a digit, unless decimals follow
    k = np.arange(left - 1, -1, -1)  # the place of each row counted from the mark, 0 next to it
    if has_comma:
        slot = k % 4 == 3
        # commas at every fourth place and only there; a digit at such a place would be a
        # number of four or more digits without separators, weighted otherwise: per cell
        if comma[~slot].any() or dig[slot].any():
            return None
        places = k - k // 4
    else:
        places = k
    used = isdigit.any(axis=1)
    if q <= 0 and not dig.any(axis=0).all():
        return None  # "-", "+." and the like: no digit
    nq = max(q, 0)
    if int(places[used[:left]].max(initial=-1)) + 1 + nq > MAX_DIGITS:
        return None
    weights = np.zeros(width)
    weights[:left] = _POW10[places + nq]
    if q > 0:
        weights[left + 1:] = _POW10[q - 1::-1]
    weights[~used] = 0.0  # (no digit there in any cell)
    digits *= isdigit
    # exact in any order of summation: every product and partial sum is a whole number below
    # 10**15 < 2**53 (MAX_DIGITS); einsum's own loop, not BLAS (no threads spun for it when a
    # library caller has not capped them, docs/startup-and-import.md)
    values = np.einsum("i,ij->j", weights, digits)
    if q > 0:
        values /= _POW10[q]
    negative = (head == 45).any(axis=0)
    if negative.any():
        values = np.where(negative, -values, values)
    return values
