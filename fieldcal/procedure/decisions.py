"""Operator decisions after a failed step (guided sessions): exclude a point, remeasure,
accept as a deviation, stop. Every decision goes to the audit trail; exclusions are kept in
the store so that ``fieldcal run`` computes the same thing."""

from __future__ import annotations

from fieldcal.errors import InputError
from fieldcal.procedure import kinds


class RunStopped(Exception):
    """The operator stopped the run (quit, end of input, a stop decision). Nothing is lost:
    running again resumes at the step where it stopped."""

    def __init__(self, reason: str, procedure: str = "", step: str = "") -> None:
        super().__init__(reason)
        self.reason, self.procedure, self.step = reason, procedure, step


def exclusion_key(procedure: str, step_id: str) -> str:
    return f"exclude/{procedure}/{step_id}"


def exclusions(store, procedure: str, step_id: str) -> dict:
    """{point: reason} excluded from the step's fit by a decision (empty when none)."""
    return dict(store.meta_get(exclusion_key(procedure, step_id)) or {})


def exclude_key(step: dict) -> str | None:
    """The key of the step's fit points a decision may exclude from (None: nothing to exclude)."""
    return kinds.kind(step["kind"]).exclude


def _refs(step: dict) -> list[str]:
    return kinds.kind(step["kind"]).refs_of(step)


def _with_exclusions(store, procedure: str, step: dict) -> dict:
    """The step with ``exclude`` from the store's decisions; unchanged (same digest) when none."""
    if exclude_key(step) is None:
        return step
    excl = exclusions(store, procedure, step["id"])
    return dict(step, exclude=sorted(excl)) if excl else step


def _decision(ctx, step, sr, operator):
    """Ask the operator about a failed step (not when a deviation was already accepted)."""
    hook = getattr(operator, "on_failure", None)
    if hook is None or sr.outcome != "fail" or "deviation" in ctx.values.get(step["id"], {}):
        return None
    return hook(ctx, step, sr)


def _audit_decision(ctx, step, decision: dict, actor: str, **extra) -> None:
    ctx.store.audit(actor, "decision", {"procedure": ctx.procedure, "step": step["id"],
                                         **{k: v for k, v in decision.items()}, **extra})


def _exclude(ctx, step, decision: dict, actor: str) -> None:
    point, reason = decision.get("point"), (decision.get("reason") or "").strip()
    key = exclude_key(step)
    where = f"{ctx.procedure}: step '{step['id']}'"
    if key is None or point not in step[key]:
        raise InputError(f"cannot exclude {point!r} from this step", context=where,
                         hint=f"exclude one of {', '.join(step[key]) if key else '(no fit points)'}")
    if not reason:
        raise InputError("an exclusion needs a reason", context=where)
    excl = exclusions(ctx.store, ctx.procedure, step["id"])
    excl[point] = reason
    _audit_decision(ctx, step, decision, actor)
    ctx.store.meta_set(exclusion_key(ctx.procedure, step["id"]), excl, actor=actor)


def measurement_steps(steps: list[dict], step: dict) -> list[dict]:
    """The operator measurement steps (measure, distances) a step depends on, in recipe order."""
    by_id = {s["id"]: s for s in steps}
    found: dict[str, dict] = {}
    todo = list(_refs(step))
    while todo:
        ref = todo.pop()
        s = by_id.get(ref)
        if s is None or ref in found:
            continue
        k = kinds.kind(s["kind"])
        if k.measurement:
            found[ref] = s
        elif not k.operator:
            todo.extend(_refs(s))
    return [s for s in steps if s["id"] in found]


def _remeasure(ctx, steps, step, decision: dict, operator) -> int:
    """Supersede the measurements behind ``step``; return the index to run again from."""
    redo = measurement_steps(steps, step)
    if not redo:
        raise InputError("nothing to remeasure for this step", context=f"{ctx.procedure}: step '{step['id']}'")
    reason = (decision.get("reason") or "").strip() or f"remeasure after {step['id']} failed"
    _audit_decision(ctx, step, decision, operator.actor, remeasure=[s["id"] for s in redo])
    for s in redo:
        if s["kind"] == "measure":
            for imp in ctx.store.imports(procedure=ctx.procedure, station=s["station"]):
                ctx.store.supersede_import(imp.id, reason, operator.actor)
        reset = getattr(operator, "reset", None)
        if reset is not None:
            reset(ctx, s)
    first = redo[0]["id"]
    return next(i for i, s in enumerate(steps) if s["id"] == first)


def _accept(ctx, step, sr, decision: dict, upstream: dict, actor: str):
    """Keep the failed result as a deviation with its reason (a new step run, same inputs)."""
    reason = (decision.get("reason") or "").strip()
    if not reason:
        raise InputError("accepting a failed result needs a reason", context=f"{ctx.procedure}: step '{step['id']}'")
    deviation = {"reason": reason, "actor": actor, "outcome": sr.outcome, "message": sr.message}
    values = dict(ctx.values[step["id"]], deviation=deviation)
    message = f"{sr.message}; accepted as a deviation by {actor}: {reason}"
    _audit_decision(ctx, step, decision, actor)
    ctx.store.record_step(ctx.procedure, step["id"], sr.outcome, message, ctx.digests[step["id"]], values, actor=actor)
    ctx.values[step["id"]] = values
    from fieldcal.procedure.run import step_digest  # run imports this module

    upstream[step["id"]] = step_digest(values)
    from dataclasses import replace

    return replace(sr, message=message)
