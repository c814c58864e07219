"""A1 references: the same letters openpyxl writes, for every column Excel has."""

from __future__ import annotations

from openpyxl.utils import get_column_letter

from fieldcal.cellref import a1


def test_a1_matches_openpyxl_for_every_excel_column():
    assert [a1(7, c) for c in (1, 2, 26, 27, 52, 702, 703, 16384)] == [
        "A7", "B7", "Z7", "AA7", "AZ7", "ZZ7", "AAA7", "XFD7"]
    assert all(a1(1, c) == f"{get_column_letter(c)}1" for c in range(1, 16385))


def test_column_letters_and_numbers_are_inverse_for_every_excel_column():
    from fieldcal.cellref import column_letters, column_number

    assert all(column_number(column_letters(c)) == c and column_letters(c) == get_column_letter(c)
               for c in range(1, 16385))
