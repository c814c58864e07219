"""rich's table as plain text, for output that is not a terminal (docs/startup-and-import.md).

Piped or logged, a rich Console (fieldcal/cli/_output.console) prints a table at its natural
width without colour: a heavy head box, one space of padding, every cell on one line. Rich lays
out every cell (about a millisecond a row, and rich itself is about 50 ms to import), so
``fieldcal run`` writes such a table itself, with the same characters. Only text that rich
would print as it is takes this path (``plain_ok``): no markup tag, no emoji code, no control
character, every character one cell wide; anything else goes through rich as before.
``tests/test_cli_boxtable.py`` compares both on generated tables.
"""

from __future__ import annotations

import os
import re
import sys
import unicodedata

from fieldcal.cli._output import PIPE_WIDTH

# what rich would read as a markup tag ("[bold]", "[/]", "[#fff]", "[@click]") or an emoji code
# (":smile:"); either (or a backslash escape before one) and the text goes through rich
_RICH_SYNTAX = re.compile(r"\[[a-z#/@]|\\\[|:\S*?:")


def _narrow(c: str) -> bool:
    """One terminal cell wide for rich (checked against rich.cells in the tests)."""
    o = ord(c)
    if 0x20 <= o < 0x7F:
        return True
    if not (0xA0 < o < 0x400 or 0x2010 <= o < 0x2300):  # Latin, Greek; punctuation, arrows, maths
        return False
    return unicodedata.category(c)[0] not in "CMZ" and unicodedata.east_asian_width(c) not in "WF"


def plain_ok(texts) -> bool:
    """True when rich prints every one of ``texts`` as it is, one cell per character."""
    for t in texts:
        if _RICH_SYNTAX.search(t):
            return False
        if not (t.isascii() and t.isprintable()) and not all(map(_narrow, t)):
            return False
    return True


def plain_stdout() -> bool:
    """True when a console() for stdout would be a plain one: not a terminal (nor told to act
    as one: FORCE_COLOR, TTY_COMPATIBLE), UTF-8, POSIX (rich's box characters unchanged)."""
    if os.name != "posix" or "FORCE_COLOR" in os.environ or os.environ.get("TTY_COMPATIBLE") == "1":
        return False
    out = sys.stdout
    try:
        if out is None or out.isatty():
            return False
    except (AttributeError, ValueError):
        return False
    return (getattr(out, "encoding", None) or "").lower().startswith("utf")


def table(title: str | None, heads, rows, right=frozenset()) -> str | None:
    """The lines rich prints for ``Table(title=title)`` with columns ``heads`` (right-justified
    where their index is in ``right``) and ``rows``; a row None is ``add_section()``. None when
    the table would not fit rich's pipe width (rich would fold it)."""
    body = [r for r in rows if r is not None]
    widths = [max([len(h)] + [len(r[i]) for r in body]) for i, h in enumerate(heads)]
    if sum(widths) + 3 * len(widths) + 1 > PIPE_WIDTH or (title is not None and len(title) > PIPE_WIDTH):
        return None

    def line(cells, bar: str) -> str:
        return bar + bar.join(" " + (c.rstrip().rjust(w) if i in right else c.ljust(w)) + " "
                              for i, (c, w) in enumerate(zip(cells, widths))) + bar

    def rule(left: str, fill: str, mid: str, end: str) -> str:
        return left + mid.join(fill * (w + 2) for w in widths) + end

    out = [] if title is None else [title]
    out += [rule("┏", "━", "┳", "┓"), line(heads, "┃"), rule("┡", "━", "╇", "┩")]
    section = rule("├", "─", "┼", "┤")
    pending = seen = False
    for r in rows:
        if r is None:
            pending = seen  # rich marks the last row so far; nothing before the first row
            continue
        if pending:
            out.append(section)
            pending = False
        out.append(line(r, "│"))
        seen = True
    out.append(rule("└", "─", "┴", "┘"))
    return "\n".join(out) + "\n"
