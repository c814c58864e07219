"""Shared rendering helpers for commands: consoles, JSON on stdout, number formats."""

from __future__ import annotations

import json
import math
import os
import sys


def console(stderr: bool = False):
    """A rich Console that respects NO_COLOR and non-tty output."""
    from rich.console import Console

    return Console(
        stderr=stderr,
        no_color=bool(os.environ.get("NO_COLOR")),
        highlight=False,
        soft_wrap=False,
    )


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
    sys.stdout.write(json.dumps(_clean(obj), ensure_ascii=False, indent=1) + "\n")
    sys.stdout.flush()


def mm(value: float, digits: int = 4) -> str:
    return f"{value:+.{digits}f}" if value != 0 else f"{0:.{digits}f}"


def outcome_style(outcome: str) -> str:
    return {"pass": "green", "warn": "yellow", "fail": "bold red", "error": "bold red"}.get(outcome, "")


def parse_floats(text: str, n: int, option: str) -> list[float]:
    """'1,2,3' -> [1.0, 2.0, 3.0]; a clear error naming the option otherwise."""
    from fieldcal.errors import InputError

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
