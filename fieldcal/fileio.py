"""Files fieldcal writes (reports, signatures, keyrings, exports, CSV tables): a temp file in
the same folder, fsync, rename, then fsync the folder (quality.md, Durability). One place."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable, Union

from fieldcal.errors import InputError


def atomic_write(path, data: Union[bytes, Callable]) -> Path:
    """Write ``data`` (bytes, or a function that writes to a binary file object) to ``path``.

    Nothing is left behind on failure; an existing file is replaced only by a complete one.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(folder))
    except OSError as exc:
        raise InputError(f"cannot write to the folder: {exc.strerror}", context=str(path)) from None
    try:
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
