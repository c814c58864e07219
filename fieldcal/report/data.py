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
from fieldcal.campaign.manifest import instrument_model, load_campaign
from fieldcal.core.instrument import is_unknown
from fieldcal.core.tolerance import worst_verdict
from fieldcal.errors import InputError, StoreError
from fieldcal.procedure import kinds
from fieldcal.procedure.decisions import exclusions
from fieldcal.procedure.outcome import StepOutcome
from fieldcal.procedure.plan import plan
from fieldcal.procedure.run import campaign_risk, field_uncertainties
from fieldcal.procedure.verdict import verdict
from fieldcal.store import Store
from fieldcal.store import rows as rec
from fieldcal.store.anchors import lost_history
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
class Decision:
    """A deviation from the plain run that the report must show with its reason: a point
    excluded from a fit, a failed result accepted as a deviation, or measurements superseded
    (remeasured). ``what`` says which, in words; ``point`` is "" when it is not about one."""

    procedure: str
    step: str
    point: str
    what: str
    who: str
    when: str
    reason: str
    kind: str  # exclusion | deviation | superseded


class ObservationSource:
    """The campaign's current observations, read from the store in id order when iterated
    (pages of ``PAGE`` ids), so a report of 200,000 observations never holds them all.
    Bounded by the last observation id at gather time: the report shows the basis state."""

    PAGE = 5000

    def __init__(self, store_path, max_id: int, count: int) -> None:
        self.store_path, self.max_id, self.count = store_path, max_id, count

    def __len__(self) -> int:
        return self.count

    def __iter__(self):
        if not self.count:
            return
        where, args = rec.filters(False)
        where = (where + " AND " if where else "WHERE ") + "o.id > ? AND o.id <= ?"
        with Store.open(self.store_path, readonly=True) as st:
            lo = 0
            while lo < self.max_id:
                hi = min(lo + self.PAGE, self.max_id)
                with st._read() as c:
                    page = rec.read_observations(c, where, (*args, lo, hi))
                yield from page
                lo = hi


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
    observations: Any                    # ObservationSource: iterable of ObservationRow, len()
    imports: dict[int, Any]              # import id -> ImportRow
    raw_names: dict[str, str]            # raw SHA-256 -> file name
    audit: list[Any]                     # AuditEntry, up to the basis head
    basis_head: str
    basis_time: str
    dates: dict[str, str]
    tool_version: str = __version__
    extra: dict = field(default_factory=dict)
    decisions: list[Decision] = field(default_factory=list)
    manifest_sha256: str = ""
    uncertainty: dict = field(default_factory=dict)  # {FIELD: {POINT: {cov, sigma}}}, as run --json
    unstated: dict = field(default_factory=dict)     # {FIELD: why it states no uncertainty}
    risk: dict = field(default_factory=dict)         # as run --json "risk" (docs/uncertainty.md)

    @property
    def n_observations(self) -> int:
        return len(self.observations)
    verdict_text: str = ""               # 'PASS with 1 accepted deviation' (fieldcal.procedure.verdict)

    def step(self, procedure: str, step_id: str) -> StepOutcome | None:
        for s in self.steps:
            if s.procedure == procedure and s.id == step_id:
                return s
        return None


def report_id_for(campaign: str, basis_head: str, supersedes: str | None, reason: str | None = None,
                  rendering: str = "") -> str:
    """``rendering``: a digest of everything else the rendered report depends on (the
    manifest, the recipes, the template, the software version, the visible signatures),
    so two renderings that differ get different ids (docs/report.md)."""
    parts = ["fieldcal-report-id/v1", campaign, basis_head, supersedes or ""]
    if supersedes:
        parts.append((reason or "").strip())  # two amendments with different reasons differ
    if rendering:
        parts.append(rendering)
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

    return verdict(steps)


def gather(folder, supersedes: str | None = None, reason: str | None = None) -> ReportData:
    """Everything the report shows, from ``folder``'s campaign.yaml and fieldcal.db."""

    campaign = load_campaign(folder)
    man = campaign.manifest
    if supersedes is not None and not (reason or "").strip():
        raise InputError("an amended report needs a reason", hint="add --reason TEXT")

    if not campaign.store_path.exists() and not lost_history(campaign.store_path):
        raise StoreError("no campaign store yet", context=str(campaign.store_path),
                         hint=f"fieldcal run {folder} creates it")
    plans = plan(campaign)  # the run's own loader: shared parameters, duplicates, stations
    # one read snapshot: everything shown is as of one moment, checked first (records.md)
    with Store.open(campaign.store_path, readonly=True) as st, st.snapshot():
        entries = st.require_intact()  # the trail it checked, in this snapshot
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
        uncertainty = field_uncertainties(st, fields)
        imports = {i.id: i for i in st.imports()}
        with st._read() as c:
            count, max_id = c.execute(
                "SELECT COUNT(o.id), COALESCE(MAX(o.id), 0) FROM observations o "
                "JOIN imports i ON i.id = o.import_id LEFT JOIN supersessions s "
                "ON s.import_id = i.id WHERE s.id IS NULL").fetchone()
        observations = ObservationSource(campaign.store_path, max_id, count)
        decisions = _decisions(st, steps, entries)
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
        extra={"report_config": dict(man.report)}, decisions=decisions,
        manifest_sha256=_file_sha256(campaign.folder / "campaign.yaml"),
        uncertainty=uncertainty, unstated=_unstated(provenance, uncertainty, campaign),
        risk=_risk(steps, man.decision_rule, campaign_risk))


def _unstated(provenance: dict, uncertainty: dict, campaign) -> dict:
    """Why each published field without a stated uncertainty has none: the campaign's unknown
    instrument model, else its publish step's note (docs/uncertainty.md)."""

    unknown = is_unknown(instrument_model(campaign))
    out = {}
    for name, prov in provenance.items():
        if name not in uncertainty:
            note = (prov.get("uncertainty") or {}).get("note")
            out[name] = ("instrument model unknown" + f" ({campaign.manifest.instrument.model})"
                         if unknown or not note else note)
    return out


def _risk(steps: list, rule: str, campaign_risk) -> dict:
    """The run's "risk" object (fieldcal.procedure.run.campaign_risk) from the stored step values."""
    details: dict = {}
    for s in steps:
        if isinstance(s.result, dict) and s.result:
            details.setdefault(s.procedure, {})[s.id] = s.result
    return dict(campaign_risk(details), decision_rule=rule)


def _file_sha256(path) -> str:
    try:
        return hashlib.sha256(open(path, "rb").read()).hexdigest()
    except OSError:
        return ""


def _decisions(st, steps: list[StepOutcome], entries: list) -> list[Decision]:
    """Exclusions, accepted deviations and superseded (remeasured) imports, in step order;
    who and when from their audit entries."""

    said = {}
    for e in entries:
        d = e.detail
        if e.action == "decision" and d.get("action") == "exclude":
            said[("x", d.get("procedure"), d.get("step"), d.get("point"))] = e
        elif e.action == "supersede" and "import_id" in d:
            said[("s", d["import_id"])] = e
    out: list[Decision] = []
    for s in steps:
        k = kinds.get(s.kind)
        if k is not None and k.exclude is not None:
            for point, reason in sorted(exclusions(st, s.procedure, s.id).items()):
                e = said.get(("x", s.procedure, s.id, point))
                out.append(Decision(s.procedure, s.id, point, "excluded from the fit",
                                    e.actor if e else "", e.created_at if e else "",
                                    str(reason), "exclusion"))
        dev = s.result.get("deviation") if isinstance(s.result, dict) else None
        if isinstance(dev, dict):
            what = (f"{dev.get('outcome', 'fail')} result accepted as a deviation: "
                    + str(dev.get("message", "")))
            if dev.get("carried_from"):
                what = (f"{dev.get('outcome', 'fail')} only through the accepted deviation of "
                        f"{dev['carried_from']}: " + str(dev.get("message", s.message)))
            out.append(Decision(s.procedure, s.id, "", what, str(dev.get("actor", "")),
                                s.created_at, str(dev.get("reason", "")), "deviation"))
    for imp in st.imports(include_superseded=True):
        if imp.superseded_by is None:
            continue
        e = said.get(("s", imp.id))
        rnd = f", round {imp.round}" if imp.round is not None else ""
        out.append(Decision(imp.procedure, "", "", f"import {imp.id} (station {imp.station}"
                            f"{rnd}) superseded: its observations are not used",
                            e.actor if e else imp.actor, e.created_at if e else "",
                            imp.supersede_reason or "", "superseded"))
    return out
