"""Tolerances and the three-state decision rule (pass, warn, fail)."""

from __future__ import annotations

from dataclasses import dataclass

WARN_FRACTION = 0.8

# A step's outcome, best first; a report's verdict adds "incomplete" (a step not yet run).
OUTCOMES = ("pass", "warn", "fail", "error")
VERDICTS = ("pass", "warn", "incomplete", "fail", "error")
OUTCOME_ORDER = {o: i for i, o in enumerate(OUTCOMES)}
VERDICT_ORDER = {o: i for i, o in enumerate(VERDICTS)}


def worst(*outcomes: str) -> str:
    """The worst of step outcomes ("pass" when there are none)."""
    return max(outcomes, key=lambda o: OUTCOME_ORDER[o]) if outcomes else "pass"


def worst_verdict(*verdicts: str) -> str:
    """The worst of report verdicts, "incomplete" between warn and fail ("pass" when none)."""
    return max(verdicts, key=lambda o: VERDICT_ORDER[o]) if verdicts else "pass"


def is_failure(outcome: str) -> bool:
    """fail or error (the exit status 1 of a run)."""
    return OUTCOME_ORDER[outcome] >= OUTCOME_ORDER["fail"]


def judge_limit(value_mm: float, limit_mm: float, warn_fraction: float = WARN_FRACTION) -> str:
    """The three-state rule for one value: over the limit fails, over ``warn_fraction`` of it
    warns, else passes."""
    if value_mm > limit_mm:
        return "fail"
    return "warn" if value_mm > warn_fraction * limit_mm else "pass"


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
    outcomes = [judge_limit(value, limits[key], tol.warn_fraction)
                for key, value in values.items() if limits.get(key) is not None]
    return worst(*outcomes)


def judge_abs(value_mm: float, limit_mm: float) -> str:
    """Two-state rule for a single deviation: |value| <= limit passes."""
    return "pass" if abs(value_mm) <= limit_mm else "fail"
