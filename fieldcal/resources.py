"""Where the shipped procedures/ and templates/ live.

In a wheel they are inside the package (``fieldcal/_data/...``, hatch force-include); in a
source checkout or an editable install they sit at the top of the repository.
"""

from __future__ import annotations

from pathlib import Path

from fieldcal.errors import FieldcalError

KINDS = ("procedures", "templates")


_found: dict[str, Path] = {}  # kept per process: the installation does not move under it


def data_dir(kind: str) -> Path:
    """The folder of shipped ``procedures`` or ``templates``."""
    got = _found.get(kind)
    if got is not None:
        return got
    if kind not in KINDS:
        raise ValueError(kind)
    here = Path(__file__).resolve().parent
    for candidate in (here / "_data" / kind, here.parent / kind):
        if candidate.is_dir():
            _found[kind] = candidate
            return candidate
    raise FieldcalError(
        f"the shipped {kind}/ folder is missing from this installation",
        context=str(here),
        hint="reinstall fieldcal (pip install .)",
    )


def shipped(kind: str, name: str) -> Path:
    """One shipped file; a clear error listing what exists when it is not there."""
    folder = data_dir(kind)
    path = folder / name
    if not path.is_file():
        have = ", ".join(sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))) or "nothing"
        raise FieldcalError(f"no shipped {kind[:-1]} {name!r}", hint=f"shipped: {have}")
    return path
