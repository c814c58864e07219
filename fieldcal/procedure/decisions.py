"""Operator decisions after a failed step (guided sessions): exclude a point, remeasure,
accept as a deviation, stop. Every decision goes to the audit trail; exclusions are kept in
the store so that ``fieldcal run`` computes the same thing."""

from __future__ import annotations

from dataclasses import replace

from fieldcal.errors import InputError
from fieldcal.procedure import kinds
from fieldcal.procedure.outcome import step_digest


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


def carried_deviation(ctx, step, steps=()) -> tuple[str, dict] | None:
    """(step id, deviation) of an accepted result this step uses, directly or through the steps
    it builds on (``steps``: the procedure's steps), or None (docs/operator.md: a failure
    downstream of an accepted deviation carries it, with no second question)."""
    by_id = {s["id"]: s for s in steps}
    todo, seen = list(_refs(step)), set()
    while todo:
        ref = todo.pop(0)
        if ref in seen:
            continue
        seen.add(ref)
        v = ctx.values.get(ref)
        dev = v.get("deviation") if isinstance(v, dict) else None
        if dev:
            return dev.get("carried_from") or ref, dev
        if ref in by_id:
            todo.extend(_refs(by_id[ref]))
    # a published field from another procedure: the step whose values it published
    names = [step["field"]] if step["kind"] == "locate" else \
        ["inner/" + m for m in step.get("methods", [])] if step["kind"] == "consistency" else []
    for name in names:
        prov = ctx.store.field_provenance(name) or {}
        if not (prov.get("procedure") and prov.get("source_step")):
            continue
        latest = ctx.store.latest_step(prov["procedure"], prov["source_step"])
        dev = (latest.result or {}).get("deviation") if latest is not None else None
        if isinstance(dev, dict):
            origin = dev.get("carried_from") or prov["source_step"]
            return (origin if ": " in origin else f"{prov['procedure']}: {origin}"), dev
    return None


def _decision(ctx, step, sr, operator, steps=()):
    """Ask the operator about a failed step (not when a deviation was already accepted; a step
    that uses an accepted result carries that deviation without asking)."""
    if sr.outcome != "fail" or "deviation" in ctx.values.get(step["id"], {}):
        return None
    carried = carried_deviation(ctx, step, steps)
    if carried is not None:
        origin, dev = carried
        first = dev.get("accepted_reason") or dev.get("reason", "")
        return {"action": "accept", "carried_from": origin, "accepted_reason": first,
                "reason": f"carries the deviation accepted at {origin}: {first}"}
    hook = getattr(operator, "on_failure", None)
    if hook is None:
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
    """Supersede the measurements behind ``step``; return the index to run again from.

    ``decision["steps"]`` (measure step ids) limits the remeasure to those stations (the one
    that failed: the other stations' data are kept). Exclusions on the steps that use the
    remeasured data are moot and withdrawn, except those named in ``decision["keep_exclusions"]``
    ("step:point"): the session asks again if the new data fail.
    """
    where = f"{ctx.procedure}: step '{step['id']}'"
    redo = measurement_steps(steps, step)
    chosen = decision.get("steps")
    if chosen:
        redo = [s for s in redo if s["id"] in chosen]
    if not redo:
        raise InputError("nothing to remeasure for this step", context=where)
    reason = (decision.get("reason") or "").strip() or f"remeasure after {step['id']} failed"
    _audit_decision(ctx, step, decision, operator.actor, remeasure=[s["id"] for s in redo])
    _withdraw_moot_exclusions(ctx, steps, redo, set(decision.get("keep_exclusions") or ()), operator.actor)
    for s in redo:
        if s["kind"] == "measure":
            for imp in ctx.store.imports(procedure=ctx.procedure, station=s["station"]):
                ctx.store.supersede_import(imp.id, reason, operator.actor)
        reset = getattr(operator, "reset", None)
        if reset is not None:
            reset(ctx, s)
    first = redo[0]["id"]
    return next(i for i, s in enumerate(steps) if s["id"] == first)


def _withdraw_moot_exclusions(ctx, steps, redo: list[dict], keep: set, actor: str) -> None:
    ids = {s["id"] for s in redo}
    for s in steps:
        if exclude_key(s) is None or not ids & {m["id"] for m in measurement_steps(steps, s)}:
            continue
        excl = exclusions(ctx.store, ctx.procedure, s["id"])
        gone = {p: r for p, r in excl.items() if f"{s['id']}:{p}" not in keep}
        if not gone:
            continue
        ctx.store.audit(actor, "exclusion_withdrawn", {"procedure": ctx.procedure, "step": s["id"],
                                                       "points": sorted(gone), "why": "remeasured: "
                                                       + ", ".join(sorted(ids))})
        ctx.store.meta_set(exclusion_key(ctx.procedure, s["id"]),
                           {p: r for p, r in excl.items() if p not in gone}, actor=actor)


def _accept(ctx, step, sr, decision: dict, upstream: dict, actor: str):
    """Keep the failed result as a deviation with its reason (a new step run, same inputs)."""
    reason = (decision.get("reason") or "").strip()
    if not reason:
        raise InputError("accepting a failed result needs a reason", context=f"{ctx.procedure}: step '{step['id']}'")
    deviation = {"reason": reason, "actor": actor, "outcome": sr.outcome, "message": sr.message}
    if decision.get("carried_from"):
        deviation["carried_from"] = decision["carried_from"]
        deviation["accepted_reason"] = decision.get("accepted_reason") or reason
        message = f"{sr.message}; {reason} (recorded by {actor})"
    else:
        message = f"{sr.message}; accepted as a deviation by {actor}: {reason}"
    values = dict(ctx.values[step["id"]], deviation=deviation)
    _audit_decision(ctx, step, decision, actor)
    ctx.store.record_step(ctx.procedure, step["id"], sr.outcome, message, ctx.digests[step["id"]], values, actor=actor)
    ctx.values[step["id"]] = values
    upstream[step["id"]] = step_digest(values)
    return replace(sr, message=message)
