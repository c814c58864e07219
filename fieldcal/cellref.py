"""A1 cell references of a spreadsheet: column letters (A..Z, AA..ZZ, AAA..) and the 1-based
row, written without openpyxl, so that reading an .xlsx export (fieldcal/io/xlsx.py) and the
report's content digest (fieldcal/report/contents.py, docs/records.md) need none.
"""

from __future__ import annotations


def a1(row: int, col: int) -> str:
    """``"B7"`` for row 7, column 2 (both 1-based)."""
    letters = ""
    while col:
        col, rem = divmod(col - 1, 26)
        letters = chr(65 + rem) + letters
    return f"{letters}{row}"
