"""One error hierarchy for fieldcal.

Every error carries a message, a context (file:line, step, point ...) and a hint.
The CLI renders it as one line plus the hint and maps the class to an exit code.
This module imports nothing from fieldcal.
"""

from __future__ import annotations


class FieldcalError(Exception):
    """Base of every error fieldcal raises on purpose.

    message : what is wrong, one sentence
    context : where (``file:line:col``, ``step 'id'``, ``point ERS3``), may be empty
    hint    : what the user can do about it, may be empty
    """

    exit_code = 2

    def __init__(self, message: str, *, context: str = "", hint: str = "") -> None:
        super().__init__(message)
        self.message = message
        self.context = context
        self.hint = hint

    def __str__(self) -> str:
        return f"{self.context}: {self.message}" if self.context else self.message

    def one_line(self) -> str:
        """The single line the CLI prints (context first, like a compiler)."""
        return str(self)


class InputError(FieldcalError):
    """Bad input: a file, a cell, a flag or a value that cannot be used (exit 2)."""


class FormatError(InputError):
    """A tracker export or table that cannot be parsed."""


class GeometryError(InputError):
    """The geometry cannot be solved: too few points, collinear, degenerate frame."""


class RecipeError(InputError):
    """A procedure recipe or campaign manifest that is invalid."""


class StoreError(FieldcalError):
    """The campaign store is missing, corrupt or refuses an operation."""


class IntegrityError(StoreError):
    """The store or its audit chain failed an integrity check (exit 1: a failed check)."""

    exit_code = 1


class SignatureError(FieldcalError):
    """A key, keyring or signature file that cannot be used."""


class ToleranceFailure(FieldcalError):
    """A result that failed its tolerance. Not a crash: exit 1."""

    exit_code = 1
