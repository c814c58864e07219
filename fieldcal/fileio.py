"""Files fieldcal writes (reports, signatures, keyrings, exports, CSV tables): a temp file in
the same folder, fsync, rename, then fsync the folder (quality.md, Durability). One place."""

from __future__ import annotations

import os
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
