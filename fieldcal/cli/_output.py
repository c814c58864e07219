"""Shared rendering helpers for commands: consoles, JSON on stdout, number formats."""

from __future__ import annotations

import io
import json
import math
import os
import sys

from fieldcal.errors import InputError

PIPE_WIDTH = 4000  # columns when the output is not a terminal: tables at their full width


def console(stderr: bool = False):
    """A rich Console that respects NO_COLOR and non-tty output.

    When the stream is not a terminal (a pipe, a log file) nothing is cut to a screen width:
    tables print at their natural width and long lines are not wrapped, so no identifier or
    number is split or ellipsised (docs/operator.md, Output that survives a pipe).
    """
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):
        tty = False
    class PipeConsole(Console):
        def on_broken_pipe(self) -> None:
            # rich exits 1 on a closed pipe; a closed pipe is not a failed check: the CLI's
            # main() turns this into a quiet exit 0
            raise BrokenPipeError()

    return PipeConsole(
        stderr=stderr,
        no_color=bool(os.environ.get("NO_COLOR")),
        highlight=False,
        soft_wrap=not tty,
        width=None if tty else PIPE_WIDTH,
    )


class _OutlivesReader(io.RawIOBase):
    """A file descriptor as a raw stream that outlives its reader: once the pipe is closed
    (``| head -1``) the descriptor is pointed at /dev/null and every later write is discarded,
    so the command finishes and its exit code still says how its checks went."""

    def __init__(self, fd: int) -> None:
        super().__init__()
        self.fd = fd
        self.closed_pipe = False
        self.stops = False  # True: raise BrokenPipeError instead (the guided session stops)

    def writable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self.fd

    def isatty(self) -> bool:
        return False

    def write(self, b) -> int:
        if not self.closed_pipe:
            try:
                return os.write(self.fd, b)
            except BrokenPipeError:
                self.closed_pipe = True
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, self.fd)
                os.close(devnull)
                if self.stops:
                    raise
        return memoryview(b).nbytes


_guard: list[_OutlivesReader] = []


def guard_stdout():
    """Replace a piped sys.stdout (the process's own, not a terminal) by one whose closed pipe
    discards the rest of the output instead of raising (docs/operator.md, Output that survives a
    pipe). Returns the stream to give back to ``unguard_stdout``, or None when nothing changed."""
    out = sys.stdout
    if out is None or out is not sys.__stdout__:
        return None  # already redirected (a test capturing it, a caller's own stream)
    try:
        fd = out.fileno()
        if os.isatty(fd):
            return None
        out.flush()
    except (AttributeError, OSError, ValueError):
        return None
    raw = _OutlivesReader(fd)
    sys.stdout = io.TextIOWrapper(io.BufferedWriter(raw), encoding=out.encoding, errors=out.errors,
                                  line_buffering=out.line_buffering)
    _guard.append(raw)
    return out


def unguard_stdout(original) -> None:
    """Flush the guarded stdout and put ``original`` back."""
    if original is None:
        return
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        pass
    sys.stdout = original
    _guard.pop()


def closed_pipe_stops() -> None:
    """For a command that stops when its reader leaves (the guided session): a closed stdout
    raises BrokenPipeError again, once, as it does without the guard."""
    if _guard:
        _guard[-1].stops = True


def _clean(obj):
    """JSON-safe: NaN/inf become None, numpy scalars and arrays become Python values."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _clean(obj.tolist())
    return obj


def print_json(obj) -> None:
    """Exactly one JSON object on stdout."""
    sys.stdout.write(dumps(obj) + "\n")
    sys.stdout.flush()


_STR = json.encoder.encode_basestring  # the C encoder's (ensure_ascii=False) where built


def dumps(obj) -> str:
    """``json.dumps(_clean(obj), ensure_ascii=False, indent=1)``, byte for byte, in one pass.

    The standard library encodes an indented document in pure Python, a generator per
    container: most of a ``run --json`` of thousands of points (docs/performance.md). Lists
    of finite floats, the bulk of such a document, are joined in one call."""
    out: list[str] = []
    _encode(obj, "\n", out)
    return "".join(out)


def _encode(o, nl: str, out: list[str]) -> None:
    t = type(o)
    if t is str:
        out.append(_STR(o))
    elif t is float or isinstance(o, float):
        out.append(float.__repr__(o) if math.isfinite(o) else "null")
    elif o is None:
        out.append("null")
    elif o is True:
        out.append("true")
    elif o is False:
        out.append("false")
    elif t is int:
        out.append(int.__repr__(o))
    elif isinstance(o, dict):
        if not o:
            out.append("{}")
            return
        if not all(type(k) is str for k in o):
            o = {str(k): v for k, v in o.items()}  # as _clean: later keys of the same text win
        inner = nl + " "
        sep = "{" + inner
        for k, v in o.items():
            out.append(sep + _STR(k) + ": ")
            _encode(v, inner, out)
            sep = "," + inner
        out.append(nl + "}")
    elif isinstance(o, (list, tuple)):
        if not o:
            out.append("[]")
            return
        inner = nl + " "
        if all(type(v) is float for v in o) and all(map(math.isfinite, o)):
            out.append("[" + inner + ("," + inner).join(map(float.__repr__, o)) + nl + "]")
            return
        sep = "[" + inner
        for v in o:
            out.append(sep)
            _encode(v, inner, out)
            sep = "," + inner
        out.append(nl + "]")
    elif hasattr(o, "tolist"):
        _encode(o.tolist(), nl, out)
    elif isinstance(o, str):
        out.append(_STR(o))
    elif isinstance(o, int):
        out.append(int.__repr__(o))
    else:
        raise TypeError(f"Object of type {t.__name__} is not JSON serializable")


def mm(value: float, digits: int = 4) -> str:
    return f"{value:+.{digits}f}" if value != 0 else f"{0:.{digits}f}"


def outcome_style(outcome: str) -> str:
    return {"pass": "green", "warn": "yellow", "fail": "bold red", "error": "bold red"}.get(outcome, "")


def parse_floats(text: str, n: int, option: str) -> list[float]:
    """'1,2,3' -> [1.0, 2.0, 3.0]; a clear error naming the option otherwise."""

    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{option} expects {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise InputError(f"{option} expects {n} finite comma-separated numbers, got {text!r}")
    return values


def parse_names(text: str | None) -> list[str]:
    return [p.strip() for p in text.split(",") if p.strip()] if text else []
