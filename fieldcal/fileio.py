"""Files fieldcal writes (reports, signatures, keyrings, exports, CSV tables): a temp file in
the same folder, fsync, rename, then fsync the folder (docs/records.md). One place.
And the one way input files are read (``read_input``): regular files only, size checked
before reading, read in bounded chunks (docs/records.md, hostile input)."""

from __future__ import annotations

import os
import re
import stat
import tempfile
from pathlib import Path
from typing import Callable, Union

from fieldcal.errors import InputError


def _umask() -> int:
    old = os.umask(0o022)
    os.umask(old)
    return old


def atomic_write(path, data: Union[bytes, Callable], mode: int | None = None) -> Path:
    """Write ``data`` (bytes, or a function that writes to a binary file object) to ``path``.

    Nothing is left behind on failure; an existing file is replaced only by a complete one.
    The file gets ``mode``, or the usual 0666 less the umask (mkstemp alone would make every
    report owner-only); private keys are written elsewhere, 0600 from the start.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(folder))
    except OSError as exc:
        raise InputError(f"cannot write to the folder: {exc.strerror}", context=str(path)) from None
    _lock(fd)  # held until the temp is renamed or the writer dies (see clean_stale_temps)
    try:
        os.fchmod(fd, mode if mode is not None else 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise InputError(f"cannot write the file: {exc.strerror}", context=str(path)) from None
        raise
    fsync_dir(folder)
    return path


TEMP_PREFIX, TEMP_SUFFIX = ".", ".tmp"  # atomic_write's temp names: .NAME.XXXXXXXX.tmp


def _lock(fd: int, wait: bool = True) -> bool:
    """An exclusive flock on ``fd`` (POSIX; elsewhere always True)."""
    try:
        import fcntl  # POSIX only: imported where the lock is taken
    except ImportError:  # pragma: no cover - non-POSIX
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        return True
    except OSError:
        return False


def clean_stale_temps(folder) -> list[Path]:
    """Remove the temp files of atomic writes that were killed in ``folder``; returns them.

    A writer holds an flock on its temp file until the rename, and the kernel drops the
    lock when the writer dies; so a temp file whose lock can be taken has no live writer
    (docs/performance.md). Only atomic_write's names (.NAME.XXXXXXXX.tmp) are considered.
    """

    try:
        import fcntl  # noqa: F401  (POSIX only: a presence check)
    except ImportError:  # pragma: no cover - no flock: a live writer cannot be told from a dead one
        return []
    pattern = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp$")
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for e in entries:
        if not pattern.match(e.name) or not e.is_file(follow_symlinks=False):
            continue
        try:
            fd = os.open(e.path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            continue
        try:
            if _lock(fd, wait=False):
                os.unlink(e.path)
                removed.append(Path(e.path))
        except OSError:
            pass
        finally:
            os.close(fd)
    return removed


def fsync_dir(folder) -> None:
    """Make a rename durable (best effort: not every file system supports it)."""
    try:
        fd = os.open(str(folder), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


MAX_INPUT_BYTES = 2_000_000_000
_CHUNK = 1 << 20


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_input(path, max_bytes: int = MAX_INPUT_BYTES, where: str | None = None) -> bytes:
    """The bytes of the regular file ``path``; InputError (exit 2) for anything else.

    Never blocks on a FIFO (opened non-blocking, refused by its type), never reads a device,
    checks the size before reading and reads at most ``max_bytes``. ``where`` (e.g. the
    campaign.yaml line naming the file) becomes the context, the path then leads the message.
    """
    p = os.fspath(path)
    ctx, lead = (str(p), "") if where is None else (where, f"{p}: ")
    if "\0" in p:
        raise InputError(f"{lead}the file name contains a NUL byte", context=ctx or repr(p))
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(p, flags)
    except FileNotFoundError:
        raise InputError(f"{lead}file not found", context=ctx, hint="check the path") from None
    except IsADirectoryError:
        raise InputError(f"{lead}is a directory, not a file", context=ctx) from None
    except OSError as exc:
        raise InputError(f"{lead}cannot read the file: {exc.strerror}", context=ctx) from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise InputError(f"{lead}is {_kind(info.st_mode)}, not a regular file", context=ctx)
        if info.st_size > max_bytes:
            raise InputError(f"{lead}file is too large ({info.st_size} bytes, limit {max_bytes})",
                             context=ctx)
        chunks, total = [], 0
        while True:
            try:
                b = os.read(fd, _CHUNK)
            except BlockingIOError:  # pragma: no cover - regular files do not block
                continue
            if not b:
                break
            total += len(b)
            if total > max_bytes:
                raise InputError(f"{lead}file is too large (over {max_bytes} bytes, and growing)",
                                 context=ctx)
            chunks.append(b)
        return b"".join(chunks)
    except OSError as exc:
        raise InputError(f"{lead}cannot read the file: {exc.strerror}", context=ctx) from None
    finally:
        os.close(fd)
