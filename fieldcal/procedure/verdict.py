"""The overall verdict of a campaign, and how accepted deviations count (docs/operator.md).

One rule for every place that states a verdict (``fieldcal run``, ``campaign status``, the
guided session's summary, the report):

- the verdict is the worst outcome of all steps, pass < warn < incomplete < fail < error; a
  step not run yet is incomplete;
- a failed step whose deviation was accepted (a named person, a reason, in the audit trail)
  is not counted as failed; when the rest pass the verdict reads "PASS with 1 accepted
  deviation" (WARN with ..., when the worst of the rest is a warning): an outcome of its own,
  never plain PASS;
- a later step that fails only because it uses an accepted result carries that deviation
  (``carried_from``): it is not asked about again and does not count a second time.

Plain Python (no numpy): the report and ``campaign status`` use it without the engine.
"""

from __future__ import annotations

from dataclasses import dataclass

from fieldcal.core.tolerance import VERDICT_ORDER as ORDER

RULE = ("overall verdict: the worst outcome of all steps (pass < warn < incomplete < fail < error; a step "
        "not run yet is incomplete). A failed step whose deviation was accepted by a named person with a "
        "reason does not count as failed: the verdict is then PASS (or WARN) with N accepted deviation(s), "
        "an outcome of its own; a later step that fails only because it uses an accepted result carries "
        "that deviation and counts once")


@dataclass(frozen=True)
class Verdict:
    outcome: str          # pass | warn | incomplete | fail | error, accepted deviations set aside
    accepted: int = 0     # accepted deviations (causes; carried ones not counted again)

    @property
    def text(self) -> str:
        """'PASS', 'FAIL', 'PASS with 1 accepted deviation', 'WARN with 2 accepted deviations'."""
        base = self.outcome.upper()
        if self.accepted and self.outcome in ("pass", "warn"):
            return f"{base} with {self.accepted} accepted deviation{'s' if self.accepted != 1 else ''}"
        return base

    @property
    def key(self) -> str:
        """The outcome with its accepted deviations, for --json: 'pass', 'pass-with-deviations' ..."""
        if self.accepted and self.outcome in ("pass", "warn"):
            return f"{self.outcome}-with-deviations"
        return self.outcome


def deviation_of(values) -> dict | None:
    """The accepted deviation recorded in a step's values, or None."""
    dev = (values or {}).get("deviation") if isinstance(values, dict) else None
    return dev if isinstance(dev, dict) else None


def accepted(outcome: str, values) -> bool:
    return outcome == "fail" and deviation_of(values) is not None


def verdict(steps) -> Verdict:
    """``steps``: (outcome, values) pairs; outcome 'pending' (or None) counts as incomplete."""
    worst, n = "pass", 0
    any_step = False
    for outcome, values in steps:
        any_step = True
        o = "incomplete" if outcome in (None, "pending") else outcome
        if accepted(o, values):
            if not deviation_of(values).get("carried_from"):
                n += 1
            continue
        if ORDER.get(o, ORDER["error"]) > ORDER[worst]:
            worst = o if o in ORDER else "error"
    return Verdict(worst if any_step else "incomplete", n)
