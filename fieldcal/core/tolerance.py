"""Tolerances and the three-state decision rule (pass, warn, fail)."""

from __future__ import annotations

from dataclasses import dataclass

WARN_FRACTION = 0.8


@dataclass(frozen=True)
class Tolerance:
    """Acceptance limits on a fit, mm. None means not checked.

    A value over its limit fails; over ``warn_fraction`` of its limit warns.
    """

    rms_mm: float | None = None
    max_mm: float | None = None
    warn_fraction: float = WARN_FRACTION

    def rule(self) -> str:
        """The decision rule in words, for reports and --json."""
        parts = []
        if self.rms_mm is not None:
            parts.append(f"RMS <= {self.rms_mm:g} mm")
        if self.max_mm is not None:
            parts.append(f"max |residual| <= {self.max_mm:g} mm")
        if not parts:
            return "no tolerance given: reported, not judged"
        return (
            " and ".join(parts)
            + f" passes; over {self.warn_fraction:g} x a limit warns; over a limit fails"
        )


def judge(tol: Tolerance, **values: float) -> str:
    """'pass' | 'warn' | 'fail' for values named like the limits (rms=..., max_abs=...)."""
    limits = {"rms": tol.rms_mm, "max_abs": tol.max_mm}
    outcome = "pass"
    for key, value in values.items():
        limit = limits.get(key)
        if limit is None:
            continue
        if value > limit:
            return "fail"
        if value > tol.warn_fraction * limit:
            outcome = "warn"
    return outcome


def judge_abs(value_mm: float, limit_mm: float) -> str:
    """Two-state rule for a single deviation: |value| <= limit passes."""
    return "pass" if abs(value_mm) <= limit_mm else "fail"
