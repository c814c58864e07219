"""Campaign operations: new, run, status, and the lock that keeps one run per campaign.

Reprocessing many campaigns (``fieldcal batch``) is fieldcal/app/batch.py; ``verify`` (the
store against its audit chain and anchors) is fieldcal/app/store_check.py, kept light for
start-up, and importable from here too."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from fieldcal.app.store_check import verify  # noqa: F401  (re-exported)
from fieldcal.campaign.batch_operator import BatchOperator
from fieldcal.campaign.folder import MANIFEST, REPORT_DIR
from fieldcal.campaign.manifest import load_campaign
from fieldcal.errors import InputError
from fieldcal.fileio import clean_stale_temps
from fieldcal.procedure.outcome import StepOutcome
from fieldcal.procedure.run import field_uncertainties, plan, run_campaign
from fieldcal.procedure.verdict import verdict
from fieldcal.report.checkpoints import write_checkpoint
from fieldcal.resources import shipped
from fieldcal.store import Store


def new_campaign(folder) -> Path:
    """Write a commented campaign.yaml template (from templates/) and an exports/ folder."""

    folder = Path(folder)
    target = folder / MANIFEST
    if target.exists():
        raise InputError("campaign.yaml already exists", context=str(target), hint="choose a new folder")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "exports").mkdir(exist_ok=True)
    shutil.copyfile(shipped("templates", "campaign.yaml"), target)
    return target


def open_store(campaign, create: bool, readonly: bool = False):
    return Store.open(campaign.store_path, create=create, readonly=readonly)


def run(folder, redo=(), operator_factory=None, on_step=None, checkpoint_signer=None,
        one_transaction: bool = False):
    """Run a campaign end to end (resumable). Returns the RunReport.

    ``one_transaction`` (batch, where nothing is shown until the campaign is done) commits
    the whole run's records together: one sync and one head-file update per campaign
    instead of one per step (docs/performance.md). Killed part-way, such a run leaves the
    store as it was before it, and the rerun does the whole run.

    With ``checkpoint_signer`` (a keys.Signer) the audit head is signed into the checkpoints
    beside the store at the end, also when the run stops on an error (docs/records.md).

    One run per campaign at a time: a second run of the same folder waits for the first
    (an advisory lock on ``.fieldcal.lock``) and then finds its steps done.
    """

    campaign = load_campaign(folder)
    with campaign_lock(campaign.folder), open_store(campaign, create=True) as store:
        clean_temps(campaign.folder)
        store.require_intact()  # never recompute from an altered store (docs/records.md)
        operator = (operator_factory or BatchOperator)(campaign, store)
        try:
            if one_transaction:
                with store.write_group():
                    return run_campaign(campaign, store, operator, redo=redo, on_step=on_step)
            return run_campaign(campaign, store, operator, redo=redo, on_step=on_step)
        finally:
            if checkpoint_signer is not None:

                write_checkpoint(store, checkpoint_signer)


def accept_history(folder, reason: str, actor: str) -> dict:
    """``campaign accept-history``: accept on purpose the history an older copy lacks."""
    campaign = load_campaign(folder)
    with campaign_lock(campaign.folder), open_store(campaign, create=False) as store:
        return store.accept_history(actor, reason)


def checkpoint(folder, signer) -> dict:
    """Sign the campaign's current audit head into its checkpoints (the store checked first)."""

    campaign = load_campaign(folder)
    with open_store(campaign, create=False) as store:
        store.require_intact()
        return write_checkpoint(store, signer)


def clean_temps(folder) -> list:
    """Temp files that killed writers left in the campaign folder and its reports/ (fileio)."""
    folder = Path(folder)
    return clean_stale_temps(folder) + clean_stale_temps(folder / REPORT_DIR)


class campaign_lock:
    """Exclusive advisory lock on a campaign folder (POSIX flock; a no-op elsewhere).

    ``wait=True`` (runs, batch) waits for the holder; ``wait=False`` (a guided session, which
    must not sit behind another) refuses with a clear error instead.
    """

    def __init__(self, folder, wait: bool = True) -> None:
        self.path = Path(folder) / ".fieldcal.lock"
        self.wait = wait
        self.fh = None

    def __enter__(self):
        try:
            import fcntl  # POSIX only: imported where the lock is taken
        except ImportError:  # pragma: no cover - non-POSIX
            return self
        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            if not self.wait:
                self.fh.close()
                self.fh = None
                raise InputError("another fieldcal session or run is using this campaign",
                                 context=str(self.path.parent), hint="finish or quit the other session first") from None

            sys.stderr.write(f"waiting: another fieldcal run or guided session is using {self.path.parent} "
                             "(Ctrl-C to give up)\n")
            sys.stderr.flush()
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc) -> None:
        if self.fh is not None:
            self.fh.close()  # releases the lock
            self.fh = None


def status(folder) -> tuple[object, list[StepOutcome], dict, object]:
    """Every step of the campaign with its latest outcome (pending when never run), the published
    fields {name: {point: [x, y, z] mm}} and the overall verdict (fieldcal.procedure.verdict)."""

    campaign = load_campaign(folder)
    plans = plan(campaign)
    rows = []
    fields = {}
    if not campaign.store_path.exists():
        for loaded, _, steps in plans:
            rows += [StepOutcome.of(loaded.name, s) for s in steps]
        return campaign, rows, fields, _verdict(rows)
    with open_store(campaign, create=False, readonly=True) as store, store.snapshot():
        for loaded, _, steps in plans:
            for s in steps:
                rows.append(StepOutcome.of(loaded.name, s, store.latest_step(loaded.name, s["id"])))
        fields = store.fields()
    return campaign, rows, fields, _verdict(rows)


def _verdict(rows):
    return verdict((r.outcome, r.result) for r in rows)


def published_uncertainty(folder) -> dict:
    """{FIELD: {POINT: {cov, sigma}}} of the published fields that state one (docs/uncertainty.md)."""

    campaign = load_campaign(folder)
    if not campaign.store_path.exists():
        return {}
    with open_store(campaign, create=False) as store:
        return field_uncertainties(store, store.fields())
