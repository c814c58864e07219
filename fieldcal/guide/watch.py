"""Watch folder: export files the tracker software drops there are picked up as they appear.

Plain stdlib polling (``os.scandir``), no new dependency. A file is reported once its size and
modification time have stayed the same over two polls and for at least ``settle`` seconds (so a
file still being written, even by a writer that pauses, is not read half-way), and reported
again only if it changes after that. Hidden and temporary names
(``.name``, ``*.tmp``, ``*.part``, ``*~``) are ignored. Files already in the folder when the
session starts are reported too: they may have been dropped while no session was running; the
session skips the ones whose bytes are already imported. A file whose import was taken back
(undo, remeasure) is imported again only when it is dropped again during the session, not
when it merely lies in the folder since before (``at_start``).
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

from fieldcal.errors import InputError

IGNORED_SUFFIXES = (".tmp", ".part", ".partial", ".crdownload", "~", ".lock")
SETTLE_S = 2.0  # a file must stay unchanged this long before it is read


class Watcher:
    """``poll()`` returns the files that became ready since the last poll, by name."""

    def __init__(self, folder, settle: float = SETTLE_S, clock=None) -> None:
        self.folder = Path(folder)
        self.settle = float(settle)
        self.clock = clock or time.monotonic
        self._since: dict[str, float] = {}   # name -> when its current signature was first seen
        if not self.folder.is_dir():
            raise InputError("the watch folder does not exist", context=str(folder),
                             hint="give the folder the tracker software exports into")
        self._last: dict[str, tuple[int, int]] = {}
        self._reported: dict[str, tuple[int, int]] = {}
        self._initial = {p.name: sig for p, sig in self._scan() or []}

    def _scan(self) -> list | None:
        """[(path, (size, mtime_ns))] of the candidate files; None when the folder cannot be read."""
        try:
            entries = sorted(os.scandir(self.folder), key=lambda e: e.name)
        except OSError:
            return None  # the folder went away for a moment (network share): try again later
        out = []
        for e in entries:
            if e.name.startswith(".") or e.name.endswith(IGNORED_SUFFIXES):
                continue
            try:
                if not e.is_file():
                    continue
                st = e.stat()
            except OSError:
                continue
            out.append((Path(e.path), (st.st_size, st.st_mtime_ns)))
        return out

    def at_start(self, path) -> bool:
        """Whether the file lies in the folder unchanged since the session started."""
        sig = self._initial.get(Path(path).name)
        return sig is not None and self._reported.get(Path(path).name, self._last.get(Path(path).name)) == sig

    def poll(self) -> list[Path]:
        scan = self._scan()
        if scan is None:
            return []
        ready = []
        seen = set()
        now = self.clock()
        for path, sig in scan:
            seen.add(path.name)
            previous = self._last.get(path.name)
            self._last[path.name] = sig
            if previous != sig:
                self._since[path.name] = now
            if sig[0] == 0 or previous != sig or self._reported.get(path.name) == sig:
                continue
            if now - self._since.get(path.name, now) < self.settle:
                continue  # unchanged, but not for long enough: the writer may only have paused
            self._reported[path.name] = sig
            ready.append(path)
        for gone in set(self._last) - seen:
            del self._last[gone]
            self._since.pop(gone, None)
        return ready

    def changed_since_reported(self, path) -> bool:
        """Whether the file changed after poll() reported it (it is still being written)."""
        name = Path(path).name
        try:
            st = Path(path).stat()
        except OSError:
            return True
        return self._reported.get(name) != (st.st_size, st.st_mtime_ns)


def sha256_of(path: Path) -> str | None:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None
