"""Watch folder: export files the tracker software drops there are picked up as they appear.

Plain stdlib polling (``os.scandir``), no new dependency. A file is reported once its size and
modification time have stayed the same over two polls (so a file still being written is not
read half-way), and reported again only if it changes after that. Hidden and temporary names
(``.name``, ``*.tmp``, ``*.part``, ``*~``) are ignored. Files already in the folder when the
session starts are reported too: they may have been dropped while no session was running; the
session skips the ones whose bytes are already in the campaign store.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from fieldcal.errors import InputError

IGNORED_SUFFIXES = (".tmp", ".part", ".partial", ".crdownload", "~", ".lock")


class Watcher:
    """``poll()`` returns the files that became ready since the last poll, by name."""

    def __init__(self, folder) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise InputError("the watch folder does not exist", context=str(folder),
                             hint="give the folder the tracker software exports into")
        self._last: dict[str, tuple[int, int]] = {}
        self._reported: dict[str, tuple[int, int]] = {}

    def poll(self) -> list[Path]:
        ready = []
        try:
            entries = sorted(os.scandir(self.folder), key=lambda e: e.name)
        except OSError:
            return []  # the folder went away for a moment (network share): try again later
        seen = set()
        for e in entries:
            if e.name.startswith(".") or e.name.endswith(IGNORED_SUFFIXES):
                continue
            try:
                if not e.is_file():
                    continue
                st = e.stat()
            except OSError:
                continue
            sig = (st.st_size, st.st_mtime_ns)
            seen.add(e.name)
            previous = self._last.get(e.name)
            self._last[e.name] = sig
            if sig[0] == 0 or previous != sig or self._reported.get(e.name) == sig:
                continue
            self._reported[e.name] = sig
            ready.append(Path(e.path))
        for gone in set(self._last) - seen:
            del self._last[gone]
        return ready


def sha256_of(path: Path) -> str | None:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None
