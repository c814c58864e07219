"""What a report renders, gathered from the campaign store (the record of truth).

``gather(folder)`` reads the manifest, the procedures' recipes (via ``plan``) and the store
and returns a frozen :class:`ReportData`. Nothing here touches openpyxl.

The report renders the store *as of its basis head*: the last audit entry that is not a
report event (``report_written``, ``report_signed``). Writing or signing a report appends
such events, so rendering an unchanged campaign again gives the same content.

Report id (documented choice): ``FC-`` + the first 16 hex digits (upper case) of

    sha256(canonical_json(["fieldcal-report-id/v1", campaign id, basis head, supersedes]))

so the same campaign state renders the same id, any new record gives a new id, and an
amended report (``supersedes`` = the old id) gets a new id that names the old one.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

from fieldcal import __version__
from fieldcal.core.tolerance import worst_verdict
from fieldcal.errors import InputError, StoreError
from fieldcal.procedure import kinds
from fieldcal.procedure.outcome import StepOutcome
from fieldcal.procedure.plan import plan
from fieldcal.store.audit import canonical_json

REPORT_ACTIONS = ("report_written", "report_signed", "signature_dropped")


@dataclass(frozen=True)
class ProcedureInfo:
    name: str
    version: int
    title: str
    sha256: str
    run_sha256: str | None  # the recipe SHA-256 recorded when its field was published


@dataclass(frozen=True)
class ReportData:
    report_id: str
    supersedes: str | None
    reason: str | None
    campaign: str
    site: str
    operator: tuple[str, str]            # (id, printed name)
    instrument: tuple[str, str]          # (model, serial)
    procedures: list[ProcedureInfo]
    steps: list[StepOutcome]
    verdict: str
    fields: dict[str, dict[str, list[float]]]
    provenance: dict[str, dict]
    observations: list[Any]              # ObservationRow
    imports: dict[int, Any]              # import id -> ImportRow
    raw_names: dict[str, str]            # raw SHA-256 -> file name
    audit: list[Any]                     # AuditEntry, up to the basis head
    basis_head: str
    basis_time: str
    dates: dict[str, str]
    tool_version: str = __version__
    extra: dict = field(default_factory=dict)
    verdict_text: str = ""               # 'PASS with 1 accepted deviation' (fieldcal.procedure.verdict)

    def step(self, procedure: str, step_id: str) -> StepOutcome | None:
        for s in self.steps:
            if s.procedure == procedure and s.id == step_id:
                return s
        return None


def report_id_for(campaign: str, basis_head: str, supersedes: str | None, reason: str | None = None) -> str:
    parts = ["fieldcal-report-id/v1", campaign, basis_head, supersedes or ""]
    if supersedes:
        parts.append((reason or "").strip())  # two amendments with different reasons differ
    h = hashlib.sha256(canonical_json(parts).encode("utf-8")).hexdigest()
    return "FC-" + h[:16].upper()


def basis(entries: list) -> int:
    """Index+1 of the basis head in ``entries`` (0 when the trail is empty)."""
    n = len(entries)
    while n and entries[n - 1].action in REPORT_ACTIONS:
        n -= 1
    return n


def _verdict(outcomes: list[str]) -> str:
    if not outcomes:
        return "incomplete"
    mapped = ["incomplete" if o == "pending" else o for o in outcomes]
    return worst_verdict(*mapped)


def _verdict_of(steps: list):
    """The overall verdict of (outcome, values) pairs, by the one rule in fieldcal.procedure.verdict
    (accepted deviations set aside and counted)."""
    from fieldcal.procedure.verdict import verdict

    return verdict(steps)


def gather(folder, supersedes: str | None = None, reason: str | None = None) -> ReportData:
    """Everything the report shows, from ``folder``'s campaign.yaml and fieldcal.db."""
    from fieldcal.campaign.manifest import load_campaign
    from fieldcal.store import Store

    campaign = load_campaign(folder)
    man = campaign.manifest
    if supersedes is not None and not (reason or "").strip():
        raise InputError("an amended report needs a reason", hint="add --reason TEXT")
    from fieldcal.store.anchors import lost_history

    if not campaign.store_path.exists() and not lost_history(campaign.store_path):
        raise StoreError("no campaign store yet", context=str(campaign.store_path),
                         hint=f"fieldcal run {folder} creates it")
    plans = plan(campaign)  # the run's own loader: shared parameters, duplicates, stations
    # one read snapshot: everything shown is as of one moment, checked first (records.md)
    with Store.open(campaign.store_path, readonly=True) as st, st.snapshot():
        st.require_intact()
        entries = st.audit_entries()
        if supersedes is not None:
            written = {e.detail.get("report_id") for e in entries if e.action == "report_written"}
            if supersedes not in written:
                raise InputError(f"--supersedes {supersedes}: no report with that id was written for this campaign",
                                 context=str(campaign.store_path),
                                 hint="name the id of the report being amended (its Summary or Signature sheet)")
        n = basis(entries)
        entries = entries[:n]
        head = entries[-1].hash if entries else "0" * 64
        stored_id = st.meta_get("campaign")
        if stored_id is not None and stored_id != man.campaign:
            raise StoreError(f"the store belongs to campaign {stored_id!r}, campaign.yaml says "
                             f"{man.campaign!r}", context=str(campaign.store_path))
        steps, procs = [], []
        for loaded, _params, psteps in plans:
            run_sha = None
            for s in psteps:
                latest = st.latest_step(loaded.name, s["id"])
                steps.append(StepOutcome.of(loaded.name, s, latest, pending="not run yet", spec=True))
                for name in kinds.kind(s["kind"]).fields_published(s):
                    prov = st.field_provenance(name) or {}
                    run_sha = prov.get("recipe_sha256", run_sha)
            procs.append(ProcedureInfo(loaded.name, loaded.recipe.version, loaded.recipe.title,
                                       loaded.sha256, run_sha))
        fields = st.fields()
        provenance = {name: st.field_provenance(name) or {} for name in fields}
        imports = {i.id: i for i in st.imports()}
        observations = st.observations()
    raw_names = {e.detail["sha256"]: e.detail.get("filename", "") for e in entries
                 if e.action == "raw_file" and "sha256" in e.detail}
    times_imp = sorted(i.created_at for i in imports.values())
    times_run = sorted(s.created_at for s in steps if s.created_at)
    dates = {"first import": times_imp[0] if times_imp else "",
             "last import": times_imp[-1] if times_imp else "",
             "first step run": times_run[0] if times_run else "",
             "last step run": times_run[-1] if times_run else "",
             "data as of (basis audit entry)": entries[-1].created_at if entries else ""}
    return ReportData(
        report_id=report_id_for(man.campaign, head, supersedes, reason), supersedes=supersedes,
        reason=reason, campaign=man.campaign, site=man.site,
        operator=(man.operator.id, man.operator.name),
        instrument=(man.instrument.model, man.instrument.serial), procedures=procs,
        steps=steps, verdict=_verdict_of([(s.outcome, s.result) for s in steps]).outcome,
        verdict_text=_verdict_of([(s.outcome, s.result) for s in steps]).text, fields=fields,
        provenance=provenance, observations=observations, imports=imports,
        raw_names=raw_names, audit=entries, basis_head=head,
        basis_time=entries[-1].created_at if entries else "", dates=dates,
        extra={"report_config": dict(man.report)})
