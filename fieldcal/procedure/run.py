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

from dataclasses import dataclass, field
from typing import Protocol

from fieldcal import __version__
from fieldcal.core.instrument import is_unknown
from fieldcal.core.tolerance import is_failure
from fieldcal.errors import FieldcalError, InputError
from fieldcal.procedure import kinds
from fieldcal.procedure.decisions import RunStopped, _accept, _decision, _exclude, _remeasure, _with_exclusions
from fieldcal.procedure.kinds._base import PUBLISH_KEY, Publish
from fieldcal.procedure.load import LoadedRecipe
from fieldcal.procedure.outcome import StepOutcome, step_digest
from fieldcal.procedure.plan import plan  # noqa: F401  (re-exported: plan(campaign))
from fieldcal.procedure.risk import campaign_risk as combine
from fieldcal.procedure.uncertainty import public, station_level, station_model
from fieldcal.procedure.verdict import Verdict, verdict


class Operator(Protocol):
    """Where a run gets its data: the batch operator reads campaign.yaml and its exports
    (fieldcal/campaign/batch_operator.py), the guided one asks a person (fieldcal/guide/operator.py)."""

    actor: str

    def station(self, ctx, step) -> dict: ...

    def level(self, ctx, step) -> dict: ...

    def measurements(self, ctx, step, points: list[str], rounds: int) -> dict: ...

    def distances(self, ctx, step) -> dict: ...

    def show(self, ctx, step, report) -> None: ...

    # optional: on_failure(ctx, step, report) -> dict | None, a decision after a failed step
    # (see fieldcal.procedure.run); reset(ctx, step) when a measurement step is redone.


@dataclass
class RunReport:
    campaign: str
    steps: list[StepOutcome] = field(default_factory=list)
    fields: dict = field(default_factory=dict)
    uncertainty: dict = field(default_factory=dict)  # field -> point -> {cov, sigma}, stated ones
    consistency: dict = field(default_factory=dict)
    method_agreement: dict = field(default_factory=dict)  # "m2 - m1" -> {points, joint}
    risk: dict = field(default_factory=dict)  # false-fail probabilities of the tolerances, and overall
    details: dict = field(default_factory=dict)  # procedure -> step id -> values

    @property
    def verdict(self):
        """The overall verdict (fieldcal.procedure.verdict): accepted deviations set aside and counted."""

        if not self.steps:
            return Verdict("pass")
        return verdict((s.outcome, self.details.get(s.procedure, {}).get(s.id)) for s in self.steps)

    @property
    def outcome(self) -> str:
        return self.verdict.outcome

    def to_json(self) -> dict:
        v = self.verdict
        return {
            "campaign": self.campaign,
            "outcome": self.outcome,
            "verdict": v.text,
            "accepted_deviations": v.accepted,
            "steps": [{"procedure": s.procedure, "id": s.id, "kind": s.kind, "outcome": s.outcome,
                       "message": s.message, "reused": s.reused} for s in self.steps],
            "fields": self.fields,
            "uncertainty": self.uncertainty,
            "consistency": self.consistency,
            "method_agreement": self.method_agreement,
            "risk": self.risk,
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
        self.steps: dict[str, dict] = {}  # the resolved steps run so far (for the uncertainty chain)
        self.models: dict | None = None  # station -> instrument model ("" the campaign's)
        self.chain_memo: dict = {}  # the uncertainty chain's memo (procedure/uncertainty.Chain)

    def field(self, name: str, required: bool = True):
        pts = self.store.field(name)
        if pts is None and required:
            raise InputError(f"field {name!r} is not published yet",
                             hint="run the procedure that publishes it first (earlier in campaign.yaml)")
        return pts

    def field_provenance(self, name: str):
        return self.store.field_provenance(name)

    def field_and_provenance(self, name: str):
        """(points, provenance) of a field from one read of the store; (None, None) if absent."""
        row = self.store.field_row(name)
        return (None, None) if row is None else (row.points, row.provenance)

    def station_spec(self, name: str):
        return self.recipe.recipe.stations[name]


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
        done: list[StepOutcome] = []
        k = 0
        while k < len(steps):
            step = _with_exclusions(store, loaded.name, steps[k])
            kind = kinds.kind(step["kind"])
            try:
                sr = _run_step(ctx, kind, step, upstream, store, operator)
            except FieldcalError as exc:
                where = exc.context or loaded.where(k)
                msg = f"{exc.message}"
                store.record_step(loaded.name, step["id"], "error", f"{where}: {msg}", "", {}, actor=operator.actor)
                if not exc.context:  # the recipe file and the step's line
                    exc.context = f"{loaded.where(k)}: step '{step['id']}'"
                else:
                    exc.message = f"{loaded.name}: step '{step['id']}': {exc.message}"
                raise
            decision = _decision(ctx, step, sr, operator, steps)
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
            run_json = getattr(kinds.kind(s["kind"]).module, "run_json", None)
            if run_json is not None:
                report.consistency.update(run_json(ctx.values[s["id"]]))
                report.method_agreement.update(ctx.values[s["id"]].get("method_agreement") or {})
    report.fields = {name: pts for name, pts in store.fields().items()}
    report.uncertainty = field_uncertainties(store, report.fields)
    report.risk = dict(campaign_risk(report.details), decision_rule=campaign.manifest.decision_rule)
    return report


def campaign_risk(details: dict) -> dict:
    """Each stated tolerance's false-fail probability (PROCEDURE:STEP[:METHOD]) and the campaign's
    overall risk, 1 - prod(1 - p) (docs/uncertainty.md); tolerances without a stated risk listed."""

    per, unstated = {}, []
    for proc, steps in details.items():
        for sid, values in steps.items():
            items = [("", values.get("risk"))] if isinstance(values, dict) and "risk" in values else []
            if isinstance(values, dict) and values.get("level_check"):
                items.append((":level", _level_risk(values["level_check"])))
            for m, res in (values.get("methods") or {}).items() if isinstance(values, dict) else ():
                items.append((":" + m, (res.get("uncertainty") or {}).get("risk") or {"stated": False}))
                if res.get("fit_risk"):  # the inside station's fit on the method's field
                    items.append((f":{m}:fit", res["fit_risk"]))
                if res.get("level_check"):
                    items.append((f":{m}:level", _level_risk(res["level_check"])))
            for suffix, r in items:
                key = f"{proc}:{sid}{suffix}"
                if r and r.get("stated"):
                    per[key] = {"false_fail": r["false_fail"], "tolerance": r.get("tolerance"), "auto": r.get("auto")}
                else:
                    unstated.append(key)
    return {"tolerances": per, "campaign_false_fail": combine(v["false_fail"] for v in per.values()),
            "not_stated": unstated, "decision_rule": "simple",
            "combination": "1 - prod(1 - p), the tolerances taken as independent"}


def _level_risk(lc: dict) -> dict:
    return ({"stated": True, "false_fail": lc["false_fail"], "tolerance": "level vs the field's vertical", "auto": True}
            if lc.get("stated") else {"stated": False})


def field_uncertainties(store, fields) -> dict:
    """{FIELD: {POINT: {cov, sigma}}} for the published fields that state an uncertainty."""

    out = {}
    for name in fields:
        unc = public((store.field_provenance(name) or {}).get("uncertainty"))
        if unc is not None:
            out[name] = unc
    return out


def _uncertainty_inputs(ctx, step, field_names) -> dict:
    """What a step's uncertainty statements depend on beyond its values (docs/uncertainty.md):
    the instrument model of its station, the stated uncertainty of the fields it reads and the
    level readings of the stations it fits; empty when none (the digest is then as before)."""

    out = {}
    if ctx.models is None:  # the same for every step of the procedure: built once
        stations = [None, *ctx.campaign.manifest.procedures[ctx.index].stations]
        ctx.models = {st or "": station_model(ctx, st) for st in stations}
    models = ctx.models
    if not all(is_unknown(m) for m in models.values()):  # every step's risk and uncertainty follow them
        out["instruments"] = {k: None if is_unknown(m) else m.as_dict() for k, m in models.items()}
    if ctx.campaign.manifest.decision_rule != "simple":
        out["decision_rule"] = ctx.campaign.manifest.decision_rule
    memo = ctx.__dict__.setdefault("uncertainty_digests", {})  # a field's, once per publish read
    for n in field_names:
        unc = (ctx.store.field_provenance(n) or {}).get("uncertainty") or {}
        if unc.get("stated"):
            hit = memo.get(n)
            if hit is None or hit[0] is not unc:
                hit = memo[n] = (unc, step_digest(unc))
            out[n] = hit[1]
    refs = [r for key in ("measure", "inside") for r in (step.get(key) if isinstance(step.get(key), list)
                                                          else [step.get(key)]) if r]
    for r in refs:
        st = (ctx.values.get(r) or {}).get("station")
        lv = station_level(ctx, st) if st else None
        if lv is not None:
            out["level:" + st] = lv
    return out


def _run_step(ctx, kind, step, upstream, store, operator) -> StepOutcome:
    # a batch step's records (its imports, its run, its field) are committed together before
    # the step is shown: one sync instead of one per record (docs/performance.md). A guided
    # operator's data is committed as it is entered, so it is not grouped.
    if getattr(operator, "group_writes", False):
        with store.write_group():
            values, d, sr, vd = _step_records(ctx, kind, step, upstream, store, operator)
    else:
        values, d, sr, vd = _step_records(ctx, kind, step, upstream, store, operator)
    ctx.values[step["id"]] = values
    ctx.steps[step["id"]] = step
    ctx.digests[step["id"]] = d
    upstream[step["id"]] = vd or step_digest(values)
    operator.show(ctx, step, sr)
    return sr


def _step_records(ctx, kind, step, upstream, store, operator):
    refs = kind.refs_of(step)
    inputs = {"recipe": ctx.recipe_sha256, "step": step, "upstream": {r: upstream.get(r) for r in refs}}
    read = list(kind.fields_read(step))
    if read:
        inputs["fields"] = {n: store.field(n) for n in read}
    extra = _uncertainty_inputs(ctx, step, read)
    if extra:
        inputs["uncertainty"] = extra
    latest = store.latest_step(ctx.procedure, step["id"])
    out = None
    data_digest = vd = None  # vd: step_digest(values) when known without encoding them again
    if kind.operator:
        out = kind.run(ctx, step)  # operator data (imports are idempotent)
        inputs["data"] = data_digest = step_digest(out.values)
    d = step_digest(inputs)
    reused = latest is not None and latest.inputs_digest == d and latest.outcome != "error"
    if reused:
        values = latest.result
        outcome, message = latest.outcome, latest.message
        run_id = latest.id
        publish = Publish.from_json(values[PUBLISH_KEY]) if PUBLISH_KEY in values else None
        if publish is None and kind.fields_published(step):
            publish = kind.run(ctx, step).publish  # a store from before the field was kept with the step
    else:
        if out is None:
            out = kind.run(ctx, step)
        values, outcome, message = out.values, out.outcome, out.message
        publish = out.publish
        if publish is not None:
            values = dict(values, **{PUBLISH_KEY: publish.to_json()})
        vd = data_digest if values is out.values else None
        run_id, text_sha, same_ascii = store.record_step_text(ctx.procedure, step["id"], outcome, message, d, values,
                                                              actor=operator.actor)
        if vd is None and same_ascii:
            # step_digest(values) hashes their canonical JSON with non-ASCII escaped and str()
            # for what JSON cannot encode: the text just stored, when it has nothing to escape
            # (it was encoded with no default, so nothing needed str())
            vd = text_sha
    if publish is not None:
        prov = dict(publish.provenance, inputs_digest=d, step_run_id=run_id)
        current = store.field_provenance(publish.field) or {}
        if current.get("inputs_digest") != d or store.field(publish.field) != publish.points:
            store.publish_field(publish.field, publish.points, prov, run_id, actor=operator.actor)
    return values, d, StepOutcome(ctx.procedure, step["id"], step["kind"], step["title"], outcome, message,
                                  reused), vd


def _apply_redo(store, plans, redo, actor) -> None:
    """Retire the latest runs of the named steps (``STEP`` or ``PROCEDURE:STEP``). Every name is
    checked first; nothing is retired when one is unknown or ambiguous."""
    wanted = list(dict.fromkeys(redo))
    if not wanted:
        return
    targets, unknown = [], []
    for key in wanted:
        hits = [(loaded.name, s["id"]) for loaded, _, steps in plans for s in steps
                if key in (s["id"], f"{loaded.name}:{s['id']}")]
        if not hits:
            unknown.append(key)
        elif len(hits) > 1:
            raise InputError(f"--redo {key}: the step id is in several procedures "
                             f"({', '.join(p for p, _ in hits)})", hint=f"say which: --redo {hits[0][0]}:{key}")
        else:
            targets.append((key, *hits[0]))
    if unknown:
        raise InputError(f"--redo: no step {', '.join(unknown)} in this campaign",
                         hint="use a step id, or PROCEDURE:STEP; fieldcal campaign status DIR lists them")
    for key, procedure, step_id in targets:
        latest = store.latest_step(procedure, step_id)
        if latest is not None:
            store.supersede_step(latest.id, f"--redo {key}", actor)


def outcome_exit_code(outcome: str) -> int:
    return 1 if is_failure(outcome) else 0
