"""A1 cell references of a spreadsheet: column letters (A..Z, AA..ZZ, AAA..) and the 1-based
row, written without openpyxl, so that reading an .xlsx export (fieldcal/io/xlsx.py) and the
report's content digest (fieldcal/report/contents.py, docs/records.md) need none.
"""

from __future__ import annotations


def column_letters(col: int) -> str:
    """``"AB"`` for column 28 (1-based)."""
    letters = ""
    while col:
        col, rem = divmod(col - 1, 26)
        letters = chr(65 + rem) + letters
    return letters


def a1(row: int, col: int) -> str:
    """``"B7"`` for row 7, column 2 (both 1-based)."""
    return f"{column_letters(col)}{row}"


def column_number(letters: str) -> int:
    """1-based column of the letters ``A``..``XFD`` of an A1 reference (upper case)."""
    n = 0
    for ch in letters:
        n = n * 26 + ord(ch) - 64
    return n


# one and two letters (A..ZZ) -> column number: a dict lookup for the .xlsx readers' cell loops
COLUMN_NUMBERS = {a + b: column_number(a + b) for a in ("", *map(chr, range(65, 91))) for b in map(chr, range(65, 91))}
