"""The column engine every text importer uses.

A :class:`Layout` says which cell holds what (``name, x, y, z, sx ...``); :func:`read_table`
turns the data lines into a :class:`~fieldcal.io.observations.Table` in mm. The text is
read in chunks of about a megabyte: a chunk whose lines all hold the same number of cells is
split in one go and its columns sliced out; number columns are converted in bulk with numpy
(``text.parse_column``). The first bad cell stops the import with ``file:line:col``.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import repeat
from typing import Callable

import numpy as np

from fieldcal.errors import FormatError, InputError
from fieldcal.io import bulk, spherical
from fieldcal.io.observations import Table
from fieldcal.io.profiles import ImportOptions, unit_factor, units_hint
from fieldcal.io.text import TextFile, choose_decimal, is_comment, parse_column, split_cells

CHUNK_CHARS = 1 << 20
_FIRST = slice(0, 1)
_COMMENT_STARTS = frozenset(("", " ", "\t", "/", "#", ";", "%"))
_COMMENT_BYTES = np.zeros(256, dtype=bool)
_COMMENT_BYTES[[10, 32, 9, 47, 35, 59, 37]] = True  # the same first characters, as bytes
NUMBER_ROLES = ("x", "y", "z", "sx", "sy", "sz", "hz", "v", "el", "d", "round")
TEXT_ROLES = ("name", "station", "time", "comment")
UNPREFIX = ("=", "+", "-", "@", "\t", "\r")
SIGMA_ROLES = ("sx", "sy", "sz")


@dataclass
class Layout:
    """Where the data sits: separator (None = spaces), first data line, column roles,
    decimal mark (``auto``, ``point``, ``comma``, ``thousands``), stated units, a custom
    splitter for layouts a plain separator cannot cut (SpatialAnalyzer names with spaces)."""

    sep: str | None
    columns: tuple[str, ...]
    start: int = 1
    decimal: str = "point"
    units: str | None = None
    angles: str | None = None
    split: Callable[[str], list[str]] | None = None


def _start_offset(text: str, start: int) -> int:
    pos = 0
    for _ in range(start - 1):
        nxt = text.find("\n", pos)
        if nxt < 0:
            return len(text)
        pos = nxt + 1
    return pos


def chunks(tf: TextFile, layout: Layout):
    """Yield ``(line_numbers, lines, block, buf)`` per chunk of about CHUNK_CHARS.

    ``buf``: when the chunk may be cut at the byte level (ASCII, a one-character separator, no
    quotes) its bytes with a final ``\n``; ``lines`` is then None and ``line_numbers`` count
    every line of ``block`` (:func:`_bounds` checks there is no comment or blank line, else
    :func:`data_lines_of` gives the data lines). Without ``buf``: the data lines, comments and
    blanks dropped."""
    text = tf.text
    sep = layout.sep
    as_bytes = layout.split is None and sep is not None and len(sep) == 1
    pos, number = _start_offset(text, layout.start), layout.start
    while pos < len(text):
        end = text.find("\n", min(pos + CHUNK_CHARS, len(text)))
        end = len(text) if end < 0 else end
        block = text[pos:end]
        if block.endswith("\n"):  # the file's last line end: no further line
            block = block[:-1]
        if as_bytes and block and '"' not in block and block.isascii():
            buf = np.frombuffer((block + "\n").encode("ascii"), dtype=np.uint8)
            count = int(np.count_nonzero(buf == 10))
            yield np.arange(number, number + count, dtype=np.int64), None, block, buf
            number += count
            pos = end + 1
            continue
        numbers, lines = data_lines_of(block, number)
        if lines:
            yield numbers, lines, block, None
        number += block.count("\n") + 1
        pos = end + 1


def data_lines_of(block: str, number: int) -> tuple[np.ndarray, list[str]]:
    """(line numbers, lines) of the data lines of ``block``, whose first line is ``number``."""
    lines = block.split("\n")
    numbers = np.arange(number, number + len(lines), dtype=np.int64)
    # a blank or comment line starts with one of these (a set of first characters is
    # cheaper than testing every line)
    if not _COMMENT_STARTS.isdisjoint(map(str.__getitem__, lines, repeat(_FIRST))):
        keep = [i for i, ln in enumerate(lines) if not is_comment(ln)]
        numbers = numbers[keep]
        lines = [lines[i] for i in keep]
    return numbers, lines


def _bounds(block: str, buf, rows: int, layout: Layout, index):
    """``(starts, ends)`` of the cells of a chunk given as bytes, when every line holds as
    many cells as the first and none is a comment or blank, else None."""
    sep = layout.sep
    width = block.count(sep, 0, max(block.find("\n"), 0) or len(block)) + 1
    if width <= max(index.values()):
        return None
    bounds = bulk.cell_bounds(buf, ord(sep), rows, width)
    if bounds is None or _COMMENT_BYTES[buf[bounds[0][:, 0]]].any():
        return None
    return bounds


def _cells(lines: list[str], layout: Layout, width: int, needed, index, path: str, numbers, block=None):
    """``get(role) -> list[str]`` for one chunk, checking every row has ``width`` cells.

    The fast path (no quotes, every line the same number of cells) splits the whole chunk at
    once and slices the columns out; ``block`` is the chunk's text, used for whole-chunk tests.
    """
    sep = layout.sep
    if block is None:
        block = "\n".join(lines)
    if layout.split is None and sep is not None and '"' not in block:
        counts = list(map(str.count, lines, repeat(sep)))
        k = counts[0] + 1
        if k > max(index.values()) and min(counts) == max(counts):
            flat = sep.join(lines).split(sep)
            return lambda role: flat[index[role]::k]
    split = layout.split or (lambda ln: split_cells(ln, sep))
    rows = []
    for i, ln in enumerate(lines):
        try:
            rows.append(split(ln))
        except FormatError as exc:  # a splitter knows the line's text, not its number
            if not exc.context:
                exc.context = f"{path}:{numbers[i]}"
            raise
    for i, row in enumerate(rows):
        if len(row) < width:
            missing = [r for r in needed if index[r] >= len(row)]
            raise FormatError(f"expected {width} columns ({', '.join(needed)}), found {len(row)}: "
                              f"missing {', '.join(missing)}", context=f"{path}:{numbers[i]}",
                              hint="check the separator or --columns")
    return lambda role: [row[index[role]] if index[role] < len(row) else "" for row in rows]


def _scaled(values: np.ndarray, factor: float) -> np.ndarray:
    """``values * factor``; in mm already (the usual case) the values themselves, as x * 1.0 is
    x bit for bit (signed zeros too), without another array of them."""
    if factor == 1.0:
        return values
    values *= factor
    return values


def read_table(tf: TextFile, layout: Layout, opts: ImportOptions, station: str) -> tuple[Table, str]:
    """Read every data row from ``layout.start``; return the table (mm) and the units used."""
    index = {role: i for i, role in enumerate(layout.columns) if role != "skip"}
    polar = "hz" in index
    want = ("name", "hz", "d", "v" if "v" in index else "el") if polar else ("name", "x", "y", "z")
    needed = [r for r in want if r in index]
    if len(needed) < 4:
        raise InputError(f"the column map needs {', '.join(('name', 'hz', 'v|el', 'd') if polar else want)}",
                         context=tf.path)
    width = max(index[r] for r in needed) + 1
    split = layout.split or (lambda ln: split_cells(ln, layout.sep))
    decimal = layout.decimal
    texts: dict[str, list[str]] = {r: [] for r in TEXT_ROLES if r in index}
    nums: dict[str, list[np.ndarray]] = {r: [] for r in NUMBER_ROLES if r in index}
    line_parts = []
    odd = False  # whether some name is empty or begins with "'"
    for numbers, lines, block, buf in chunks(tf, layout):
        bounds = None if buf is None else _bounds(block, buf, len(numbers), layout, index)
        if bounds is None:
            if lines is None:
                numbers, lines = data_lines_of(block, int(numbers[0]))
                if not lines:
                    continue
            get = _cells(lines, layout, width, needed, index, tf.path, numbers, block)
        else:
            starts, ends = bounds

            def get(role, buf=buf, starts=starts, ends=ends):
                return bulk.text_column(buf, starts[:, index[role]], ends[:, index[role]])
        plain = block.isascii() and "_" not in block  # (numbers: one test per chunk, not per column)
        if decimal == "auto":
            sample = [c for r in (("hz", "d") if polar else ("x", "y", "z")) for c in get(r)[:200]]
            decimal = choose_decimal(sample, layout.sep, opts.decimal, tf.path)
        for role, out in texts.items():
            cut = None
            if bounds is not None:
                j = index[role]
                if role == "station" and bulk.same_text(buf, starts[:, j], ends[:, j]):
                    out.extend([block[starts[0, j]:ends[0, j]].strip()] * len(numbers))
                    continue
                cut = bulk.stripped(buf, starts[:, j], ends[:, j])  # str.strip on the bytes
            if cut is None:
                cells = list(map(str.strip, get(role)))
                if role == "name":
                    odd = odd or "" in cells or "'" in "".join(map(str.__getitem__, cells, repeat(_FIRST)))
            else:
                cells = bulk.text_column(buf, *cut)
                if role == "name":  # an empty name, or one that may carry the OWASP prefix
                    odd = odd or bool((cut[0] == cut[1]).any() or (buf[cut[0]] == 39).any())
            out.extend(cells)
        for role, out in nums.items():
            col = index[role] + 1
            def where(i, nb=numbers, col=col):
                return f"{tf.path}:{nb[i]}:{col}"
            dec = "point" if role == "round" else decimal
            values = None
            if bounds is not None:  # the bytes, checked and converted in bulk where plainly right
                values = bulk.column(buf, starts[:, col - 1], ends[:, col - 1], dec)
            if values is None:  # the per-cell rules, which name a bad cell
                values = parse_column(get(role), role, where, decimal=dec, optional=role in SIGMA_ROLES,
                                      plain=plain)
            out.append(values)
        line_parts.append(numbers)
    if "station" in texts:  # one object per station name: later sets and groupings hash each once
        same = {s: s for s in dict.fromkeys(texts["station"])}
        if len(same) == 1:  # (one instrument position: the usual case)
            texts["station"] = [next(iter(same))] * len(texts["station"])
        else:
            texts["station"] = list(map(same.__getitem__, texts["station"]))
    if not line_parts:
        raise FormatError("no points in the file: no data rows", context=tf.path,
                          hint="is the file empty or all comments?")
    lines_all = np.concatenate(line_parts)
    # fieldcal's own CSV exports prefix formula-like names with ' (OWASP); reading them back
    # gives the original name, so a name round-trips exactly
    names = texts["name"]
    if odd:
        names = [t[1:] if t[:1] == "'" and t[1:2] in UNPREFIX else t for t in names]
    texts["name"] = names
    if odd and "" in names:
        i = names.index("")
        raise FormatError("empty point name", context=f"{tf.path}:{lines_all[i]}:{index['name'] + 1}",
                          hint="every row needs a name")
    num = {r: np.concatenate(parts) for r, parts in nums.items()}
    if opts.units and layout.units and unit_factor(opts.units) != unit_factor(layout.units):
        raise InputError(f"the file states {layout.units} but {opts.units} was asked for", context=tf.path,
                         hint="drop --units (or units: in the profile); the file's own unit wins")
    units = opts.units or layout.units or opts.default_units
    if units is None:
        raise InputError("the file does not state its units", context=tf.path, hint=units_hint())
    factor = unit_factor(units, tf.path)
    n = len(names)
    if polar:
        xyz = spherical.to_xyz(num["hz"], num.get("v"), num.get("el"), num["d"] * factor,
                               opts.merged(angles=opts.angles or layout.angles), tf.path)
        fields: tuple[str, ...] = ("hz", "v" if "v" in index else "el", "d")
    else:
        xyz = _scaled(np.column_stack([num["x"], num["y"], num["z"]]), factor)
        fields = ("x", "y", "z")
    sigma = None
    if any(r in num for r in SIGMA_ROLES):
        sigma = _scaled(np.column_stack([num.get(r, np.full(n, np.nan)) for r in SIGMA_ROLES]), factor)
    rounds = None
    if "round" in num:
        rnd = num["round"]
        bad = np.flatnonzero((rnd < 1) | (rnd != np.round(rnd)))
        if len(bad):
            raise FormatError("a round must be a whole number from 1",
                              context=f"{tf.path}:{lines_all[bad[0]]}:{index['round'] + 1}")
        rounds = rnd.astype(np.int64)

    def locate(i: int, role: str) -> tuple[int, int, str]:
        k = index[role]
        cells = split(tf.line(int(lines_all[i])))
        return int(lines_all[i]), k + 1, (cells[k].strip() if k < len(cells) else "")

    table = Table(names, xyz, lines_all, texts.get("station") or [station] * n, sigma, rounds,
                  texts.get("time"), texts.get("comment"),
                  fields=fields + tuple(r for r in SIGMA_ROLES if r in index), locate=locate)
    return table, units
