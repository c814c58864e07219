"""``fieldcal batch``: reprocess many campaigns, ``jobs`` at a time; one campaign's failure never
stops the others. With ``--report`` each campaign's report is written (and signed) by the worker
that ran it, so this sits above both the campaign operations and the report package
(docs/architecture.md)."""

from __future__ import annotations

import gc
import signal
import time
from dataclasses import dataclass, field

from fieldcal.app.campaigns import run
from fieldcal.app.pool import run_pool
from fieldcal.campaign.manifest import load_campaign
from fieldcal.errors import FieldcalError
from fieldcal.procedure.plan import plan
from fieldcal.report.compose import load_renderers
from fieldcal.report.keys import load_signer
from fieldcal.report.writer import write_report


@dataclass(frozen=True)
class BatchResult:
    folder: str
    campaign: str
    outcome: str  # pass | warn | fail | error
    message: str
    seconds: float
    report: str | None = None      # with --report: the .xlsx written (DIR/reports/REPORT-ID.xlsx)
    report_id: str | None = None
    signature: str | None = None   # with --sign: REPORT.xlsx.sig.json


@dataclass(frozen=True)
class BatchReport:
    """``batch --report``: write each campaign's report after its run, signed when ``sign``
    names a key (``meaning`` prepared/reviewed/approved); the passphrase unlocks it once per
    worker, never per campaign."""

    sign: str | None = None
    meaning: str | None = None
    key_dir: str | None = None
    passphrase: str | None = field(default=None, repr=False)


def batch_worker_state(report: BatchReport | None):
    """Once per worker: (report options, the unlocked signer or None)."""
    if report is None or report.sign is None:
        return report, None
    return report, load_signer(report.sign, report.passphrase or "", report.key_dir)


def prepare_workers(folders: list[str], report: BatchReport | None):
    """Once, in the parent before the workers fork, what every worker would otherwise do for
    itself (docs/performance.md): unlock the key (scrypt), load and check the recipes the
    first campaign plans (kept per process) with the step kinds they use, and import the
    report's rendering. The forked workers inherit all of it. Returns the workers' state."""
    state = batch_worker_state(report)
    try:
        plan(load_campaign(folders[0]))
    except FieldcalError:  # that campaign's own run reports it
        pass
    if report is not None:
        load_renderers()
    return state


def _inherited(state):
    """A forked worker's state: what prepare_workers made in the parent.

    What the worker inherited (modules, recipes, the key) is frozen out of the cyclic garbage
    collector's passes, and its youngest generation is collected every 10,000 allocations
    instead of 700: a campaign allocates some 10^5 short-lived containers, nearly all freed by
    reference counting, and the default passes cost about 1 % of its CPU, these about 0.4 % (docs/performance.md)."""
    gc.freeze()
    gc.set_threshold(10_000, *gc.get_threshold()[1:])
    return state


def run_one_for_batch(folder: str, state=(None, None)) -> BatchResult:
    """Run one campaign (and write its report) in a worker; never raises (a failure is a result)."""

    report, signer = state
    t0 = time.perf_counter()
    name = ""
    try:
        rep = run(folder, one_transaction=True)
        name = rep.campaign
        n_bad = sum(1 for s in rep.steps if s.outcome in ("fail", "error"))
        msg = f"{len(rep.steps)} steps, {n_bad} failed" if n_bad else f"{len(rep.steps)} steps"
        extra = {}
        if report is not None:
            try:
                res = write_report(folder, None, None, signer, report.meaning if signer else None)
            except FieldcalError as exc:  # the run stands; the report is what failed
                return BatchResult(folder, name, "error", f"{msg}; report not written: {exc.one_line()}",
                                   time.perf_counter() - t0)
            extra = {"report": str(res.path), "report_id": res.report_id,
                     "signature": str(res.sig_path) if res.sig_path else None}
            msg += f"; report signed ({report.meaning})" if res.sig_path else "; report written"
        return BatchResult(folder, rep.campaign, rep.outcome, msg, time.perf_counter() - t0, **extra)
    except FieldcalError as exc:
        return BatchResult(folder, name, "error", exc.one_line(), time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - one campaign's crash never stops the others
        return BatchResult(folder, name, "error", f"internal error: {type(exc).__name__}: {exc}",
                           time.perf_counter() - t0)


def _worker_died(folder: str, exitcode: int | None) -> BatchResult:
    how = f"exit code {exitcode}"
    if exitcode is not None and exitcode < 0:
        try:
            how = signal.Signals(-exitcode).name
        except ValueError:
            how = f"signal {-exitcode}"
    return BatchResult(folder, "", "error", f"the worker running this campaign died ({how}); what the store "
                       f"acknowledged is kept: rerun it with fieldcal run {folder}", 0.0)


def batch(folders, jobs: int = 1, on_done=None, report: BatchReport | None = None) -> list[BatchResult]:
    """Reprocess many campaigns, ``jobs`` at a time (processes); results in input order.

    With ``report`` each campaign's report is written (and signed) by the worker that ran it.
    A worker that dies (a signal) costs only its campaign, reported as an error; workers end
    when this process ends (fieldcal/app/pool.py). The key is unlocked once, here, and the
    workers fork with it (prepare_workers).
    """
    folders = [str(f) for f in folders]
    if jobs <= 1 or len(folders) <= 1:
        state = batch_worker_state(report)
        out = []
        for f in folders:
            r = run_one_for_batch(f, state)
            out.append(r)
            if on_done:
                on_done(r)
        return out

    return run_pool(folders, jobs, run_one_for_batch, _worker_died, init=_inherited,
                    init_args=(prepare_workers(folders, report),), on_done=on_done)
