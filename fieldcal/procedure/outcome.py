"""A step of a campaign and its outcome: what the engine reports after running it, what the
campaign status lists and what the report reads (one record for all three), and the digest
that decides whether a finished step is reused."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

from fieldcal.store.audit import canonical_json


@dataclass(frozen=True)
class StepOutcome:
    procedure: str
    id: str
    kind: str
    title: str
    outcome: str                 # pass | warn | fail | error, or pending (never run)
    message: str
    reused: bool = False         # the engine reused the stored run (same inputs)
    created_at: str = ""         # when the latest run was recorded (UTC), "" when never run
    result: dict = field(default_factory=dict)   # the values of the latest run
    spec: dict = field(default_factory=dict)     # the resolved recipe step (tolerances, points ...)

    def status_json(self) -> dict:
        """The entry of ``fieldcal campaign status --json``."""
        return {"procedure": self.procedure, "id": self.id, "kind": self.kind, "title": self.title,
                "outcome": self.outcome, "message": self.message, "when": self.created_at}

    @classmethod
    def of(cls, procedure: str, step: dict, latest=None, *, pending: str = "", spec: bool = False) -> StepOutcome:
        """A recipe step with its latest stored run (a store StepRun), or pending when none."""
        extra = {"spec": step} if spec else {}
        if latest is None:
            return cls(procedure, step["id"], step["kind"], step["title"], "pending", pending, **extra)
        return cls(procedure, step["id"], step["kind"], step["title"], latest.outcome, latest.message,
                   created_at=latest.created_at, result=latest.result, **extra)


def step_digest(obj) -> str:
    """SHA-256 of a step's inputs or values (the reuse digest kept with every step run).

    Canonical JSON with non-ASCII text escaped and anything else JSON cannot encode as its
    str(): the encoding every stored digest was made with, so it must never change (a
    change would make every finished step of every campaign run again).
    """
    return hashlib.sha256(canonical_json(obj, ascii_only=True, default=str).encode("ascii")).hexdigest()
