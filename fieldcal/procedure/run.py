"""The step engine: runs a campaign's procedures in order, resumable, one code path for batch
and guided runs (the operator is injected).

A finished step is not redone: each step's inputs are digested (recipe, resolved step,
upstream values, operator data); when the latest recorded run has the same digest its stored
values are reused. ``redo`` retires the named steps' runs first.

After a step that fails, an operator with ``on_failure(ctx, step, report)`` may decide
(a dict with ``action``): ``remeasure`` (the step's measurements are superseded and measured
again), ``exclude`` a point with a reason (kept in the store, so ``fieldcal run`` sees it too),
``accept`` with a reason (a deviation in the step's values and the audit trail) or ``stop``.
None (and an operator without the hook, like the batch operator) continues.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from fieldcal import __version__
from fieldcal.errors import FieldcalError, InputError, RecipeError
from fieldcal.procedure.load import LoadedRecipe, check_semantics, load_recipe, parameter_values, resolve_path, resolved_steps
from fieldcal.procedure.steps import OUTCOME_ORDER, REGISTRY, worst

OPERATOR_KINDS = ("station", "level", "measure", "distances")
EXCLUDABLE = {"locate": "points", "transfer": "common", "consistency": "reference"}  # kind -> fit points key
_REF_KEYS = ("level", "measure", "transforms", "source", "target", "outside", "inside", "distances")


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


def digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()


@dataclass(frozen=True)
class StepReport:
    procedure: str
    id: str
    kind: str
    title: str
    outcome: str
    message: str
    reused: bool = False


@dataclass
class RunReport:
    campaign: str
    steps: list[StepReport] = field(default_factory=list)
    fields: dict = field(default_factory=dict)
    consistency: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)  # procedure -> step id -> values

    @property
    def outcome(self) -> str:
        return worst(*(s.outcome for s in self.steps)) if self.steps else "pass"

    def to_json(self) -> dict:
        return {
            "campaign": self.campaign,
            "outcome": self.outcome,
            "steps": [{"procedure": s.procedure, "id": s.id, "kind": s.kind, "outcome": s.outcome,
                       "message": s.message, "reused": s.reused} for s in self.steps],
            "fields": self.fields,
            "consistency": self.consistency,
            "fieldcal_version": __version__,
        }


class Context:
    """What a step sees: its procedure, parameters, earlier values, fields, the operator."""

    def __init__(self, index, loaded: LoadedRecipe, params, store, operator, campaign):
        self.index = index
        self.procedure = loaded.name
        self.recipe = loaded
        self.recipe_sha256 = loaded.sha256
        self.params = params
        self.store = store
        self.operator = operator
        self.campaign = campaign
        self.values: dict[str, dict] = {}
        self.digests: dict[str, str] = {}
        self.pending_publish = None

    def field(self, name: str, required: bool = True):
        pts = self.store.field(name)
        if pts is None and required:
            raise InputError(f"field {name!r} is not published yet",
                             hint="run the procedure that publishes it first (earlier in campaign.yaml)")
        return pts

    def field_provenance(self, name: str):
        return self.store.field_provenance(name)

    def station_spec(self, name: str):
        return self.recipe.recipe.stations[name]


def plan(campaign) -> list[tuple[LoadedRecipe, dict, list[dict]]]:
    """Load and check every procedure of the campaign: recipes, parameters, stations, fields."""
    out, published, seen = [], set(), set()
    for i, entry in enumerate(campaign.manifest.procedures):
        where = campaign.where("procedures", i, "run")
        try:
            loaded = load_recipe(resolve_path(entry.run, campaign.folder))
        except RecipeError as exc:
            if not exc.context:
                exc.context = where
            raise
        if loaded.name in seen:
            raise RecipeError(f"procedure {loaded.name!r} is listed twice", context=where)
        seen.add(loaded.name)
        params = parameter_values(loaded, entry.parameters, campaign.where("procedures", i, "parameters"))
        check_semantics(loaded, params)
        for st in entry.stations:
            if st not in loaded.recipe.stations:
                raise RecipeError(
                    f"station {st!r} is not a station of {loaded.name} ({', '.join(loaded.recipe.stations)})",
                    context=campaign.where("procedures", i, "stations", st))
        steps = resolved_steps(loaded, params)
        for k, s in enumerate(steps):
            if s["kind"] == "locate" and s["field"] not in published:
                raise RecipeError(
                    f"step '{s['id']}': field: {s['field']!r} is not published by an earlier procedure",
                    context=loaded.where(k, "field"),
                    hint=f"campaign {campaign.where('procedures', i)}: list the procedure that publishes it first")
            if s["kind"] == "publish":
                published.add(s["field"])
        out.append((loaded, params, steps))
    return out


def run_campaign(campaign, store, operator, redo=(), on_step=None) -> RunReport:
    """Run every procedure of ``campaign`` against ``store`` with data from ``operator``."""
    plans = plan(campaign)
    report = RunReport(campaign.manifest.campaign)
    if store.meta_get("campaign") != campaign.manifest.campaign:
        store.meta_set("campaign", campaign.manifest.campaign, actor=operator.actor)
    _apply_redo(store, plans, redo, operator.actor)
    for i, (loaded, params, steps) in enumerate(plans):
        ctx = Context(i, loaded, params, store, operator, campaign)
        upstream: dict[str, str] = {}
        done: list[StepReport] = []
        k = 0
        while k < len(steps):
            step = _with_exclusions(store, loaded.name, steps[k])
            kind = REGISTRY[step["kind"]]
            try:
                sr = _run_step(ctx, kind, step, upstream, store, operator)
            except FieldcalError as exc:
                where = exc.context or loaded.where(k)
                msg = f"{exc.message}"
                store.record_step(loaded.name, step["id"], "error", f"{where}: {msg}", "", {}, actor=operator.actor)
                if not exc.context:
                    exc.context = f"{loaded.name}: step '{step['id']}'"
                else:
                    exc.message = f"{loaded.name}: step '{step['id']}': {exc.message}"
                raise
            decision = _decision(ctx, step, sr, operator)
            if decision is not None:
                action = decision.get("action")
                if action == "stop":
                    raise RunStopped(decision.get("reason") or "stopped by the operator", loaded.name, step["id"])
                if action == "exclude":
                    _exclude(ctx, step, decision, operator.actor)
                    continue  # the same step again, without the point
                if action == "remeasure":
                    k = _remeasure(ctx, steps, step, decision, operator)
                    del done[k:]
                    continue
                if action == "accept":
                    sr = _accept(ctx, step, sr, decision, upstream, operator.actor)
                else:
                    raise InputError(f"unknown decision {action!r}", context=f"{loaded.name}: step '{step['id']}'")
            done.append(sr)
            k += 1
            if on_step:
                on_step(ctx, step, sr)
        report.steps.extend(done)
        report.details[loaded.name] = dict(ctx.values)
        for s in steps:
            if s["kind"] == "consistency":
                report.consistency.update(_consistency_json(ctx.values[s["id"]]))
    report.fields = {name: pts for name, pts in store.fields().items()}
    return report


def _run_step(ctx, kind, step, upstream, store, operator) -> StepReport:
    refs = _refs(step)
    inputs = {"recipe": ctx.recipe_sha256, "step": step, "upstream": {r: upstream.get(r) for r in refs}}
    if step["kind"] in ("locate", "consistency"):
        names = [step["field"]] if step["kind"] == "locate" else ["inner/" + m for m in step["methods"]]
        inputs["fields"] = {n: store.field(n) for n in names}
    latest = store.latest_step(ctx.procedure, step["id"])
    out = None
    if step["kind"] in OPERATOR_KINDS:
        out = kind.fn(ctx, step)  # operator data (imports are idempotent)
        inputs["data"] = digest(out.values)
    d = digest(inputs)
    reused = latest is not None and latest.inputs_digest == d and latest.outcome != "error"
    if reused:
        values = latest.result
        outcome, message = latest.outcome, latest.message
        run_id = latest.id
        if step["kind"] == "publish":
            kind.fn(ctx, step)
    else:
        if out is None:
            out = kind.fn(ctx, step)
        values, outcome, message = out.values, out.outcome, out.message
        run_id = store.record_step(ctx.procedure, step["id"], outcome, message, d, values, actor=operator.actor)
    if step["kind"] == "publish" and ctx.pending_publish:
        name, points, prov = ctx.pending_publish
        prov = dict(prov, inputs_digest=d, step_run_id=run_id)
        current = store.field_provenance(name) or {}
        if current.get("inputs_digest") != d or store.field(name) != points:
            store.publish_field(name, points, prov, run_id, actor=operator.actor)
        ctx.pending_publish = None
    ctx.values[step["id"]] = values
    ctx.digests[step["id"]] = d
    upstream[step["id"]] = digest(values)
    sr = StepReport(ctx.procedure, step["id"], step["kind"], step["title"], outcome, message, reused)
    operator.show(ctx, step, sr)
    return sr


def _refs(step: dict) -> list[str]:
    refs = []
    for key in _REF_KEYS:
        v = step.get(key)
        if isinstance(v, str):
            refs.append(v)
        elif isinstance(v, list):
            refs.extend(v)
    return refs


def _with_exclusions(store, procedure: str, step: dict) -> dict:
    """The step with ``exclude`` from the store's decisions; unchanged (same digest) when none."""
    if step["kind"] not in EXCLUDABLE:
        return step
    excl = exclusions(store, procedure, step["id"])
    return dict(step, exclude=sorted(excl)) if excl else step


def _decision(ctx, step, sr: StepReport, operator):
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
    key = EXCLUDABLE.get(step["kind"])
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
        if s["kind"] in ("measure", "distances"):
            found[ref] = s
        elif s["kind"] not in OPERATOR_KINDS:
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


def _accept(ctx, step, sr: StepReport, decision: dict, upstream: dict, actor: str) -> StepReport:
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
    upstream[step["id"]] = digest(values)
    return StepReport(sr.procedure, sr.id, sr.kind, sr.title, sr.outcome, message, sr.reused)


def _apply_redo(store, plans, redo, actor) -> None:
    wanted = set(redo)
    if not wanted:
        return
    known = set()
    for loaded, _, steps in plans:
        for s in steps:
            for key in (s["id"], f"{loaded.name}:{s['id']}"):
                if key in wanted:
                    known.add(key)
                    latest = store.latest_step(loaded.name, s["id"])
                    if latest is not None:
                        store.supersede_step(latest.id, f"--redo {key}", actor)
    unknown = wanted - known
    if unknown:
        raise InputError(f"--redo: no step {', '.join(sorted(unknown))} in this campaign",
                         hint="use a step id, or PROCEDURE:STEP; fieldcal campaign status DIR lists them")


def _consistency_json(values: dict) -> dict:
    out = {}
    for m, res in values.get("methods", {}).items():
        out[m] = {p: {k: v[k] for k in ("mean_diff", "abs_mean_diff", "max_diff", "mean_out", "mean_in",
                                         "outcome_axes", "outcome")} for p, v in res["points"].items()}
    return out


def outcome_exit_code(outcome: str) -> int:
    return 1 if OUTCOME_ORDER[outcome] >= OUTCOME_ORDER["fail"] else 0
