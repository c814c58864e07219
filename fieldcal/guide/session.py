"""A guided session: lock the campaign, open its store, say where it stands (start or resume),
run the engine with the guided operator, then the summary and the offer of a report.

Nothing is kept outside the store: a session that is killed, interrupted or whose input
ends loses no acknowledged observation, and the next ``fieldcal guide DIR`` resumes at the
step where it stopped (it says so). Every prompt, answer and decision goes to the audit trail.
"""

from __future__ import annotations

import os
import signal
import sys
from dataclasses import dataclass, field

from fieldcal.app.campaigns import campaign_lock, open_store
from fieldcal.campaign.manifest import load_campaign
from fieldcal.errors import FieldcalError, InputError
from fieldcal.guide.entry import station_state
from fieldcal.guide.measure import Rewind
from fieldcal.guide.operator import GuidedOperator
from fieldcal.guide.panels import Screen
from fieldcal.guide.prompts import (
    EndOfInput,
    LineSource,
    Prompter,
    QuitRequested,
    ScriptedAnswerError,
    parse_choice,
    parse_yes_no,
)
from fieldcal.guide.watch import Watcher
from fieldcal.procedure.decisions import exclude_key, exclusions
from fieldcal.procedure.run import RunStopped, plan, run_campaign
from fieldcal.report import keys
from fieldcal.report.checkpoints import write_checkpoint
from fieldcal.report.writer import write_report


@dataclass(frozen=True)
class ResumeInfo:
    """Where a session starts: resumed or new, the words for the operator, and the next step
    (``{"procedure", "step"}``; empty when nothing was done yet or everything is)."""

    resumed: bool
    message: str
    next: dict = field(default_factory=dict)


def step_done(latest) -> bool:
    """A recorded step run that the session does not ask about again: not an error, and not a
    failure without a decision (a failure with an accepted deviation is done)."""
    if latest is None or latest.outcome == "error":
        return False
    return latest.outcome != "fail" or "deviation" in (latest.result or {})


def last_stop(store) -> str | None:
    """How the last session ended: the reason of its guide_stop (only one after the latest
    guide_session counts); "" when it has none (killed); None when there was no session."""
    for e in reversed(store.audit_entries()):
        if e.action == "guide_stop":
            return e.detail.get("reason")
        if e.action == "guide_session":
            return None if e.detail.get("event") == "complete" else ""
    return None


def resume_info(campaign, store, plans) -> ResumeInfo:
    total = sum(len(steps) for _, _, steps in plans)
    done, nxt = 0, None
    for loaded, _, steps in plans:
        for s in steps:
            latest = store.latest_step(loaded.name, s["id"])
            if nxt is None and step_done(latest):
                done += 1
            elif nxt is None:
                nxt = (loaded, s)
    name = campaign.manifest.campaign
    if done == 0 and not store.imports():
        return ResumeInfo(False, f"Starting campaign {name}: {total} steps in {len(plans)} procedures. "
                                 "Type help at any prompt; quit stops (resumable).")
    if nxt is None:
        return ResumeInfo(True, f"Campaign {name}: all {total} steps are done; the results follow.")
    loaded, s = nxt
    msg = (f"Resuming campaign {name} where it stopped: {done} of {total} steps done; "
           f"next: {loaded.name}: {s['title']} [{s['id']}]")
    if s["kind"] == "measure":
        st = station_state(store, loaded.name, s["station"], list(s["points"]), int(s["rounds"]))
        msg += (f"; station {s['station']}: {len(st.imports)} import(s) kept, "
                f"{len(st.complete_rounds)} of {s['rounds']} rounds complete")
    last = last_stop(store)
    if last:
        msg += f" (the last session stopped: {last})"
    elif last == "":
        msg += " (the last session ended without a clean stop: killed or lost)"
    return ResumeInfo(True, msg + ".", {"procedure": loaded.name, "step": s["id"]})


def status_rows(store, plans) -> list[tuple[str, str, str, str]]:
    rows = []
    for loaded, _, steps in plans:
        for s in steps:
            latest = store.latest_step(loaded.name, s["id"])
            outcome = latest.outcome if latest else "pending"
            if outcome == "fail" and "deviation" in (latest.result or {}):
                outcome = "accepted"  # a failure whose deviation was accepted (procedure.verdict)
            rows.append((loaded.name, s["id"], outcome, latest.message if latest else ""))
    return rows


def run_guide(folder, watch=None, plain: bool = False, stdin=None, checkpoint_signer=None) -> int:
    """Run a guided session on a campaign folder. Returns the exit code (0; 130 on Ctrl-C, 129
    when the terminal closed). With ``checkpoint_signer`` (a keys.Signer) the audit head is
    signed into the checkpoints when the session ends, however it ends (docs/records.md)."""

    campaign = load_campaign(folder)
    plans = plan(campaign)
    stdin = stdin or sys.stdin
    tty = stdin.isatty()
    plain = plain or bool(os.environ.get("NO_COLOR")) or not (tty and sys.stdout.isatty())
    watcher = Watcher(watch) if watch else None
    screen = Screen(plain, wrap=plain and sys.stdout.isatty())
    with campaign_lock(campaign.folder, wait=False), open_store(campaign, create=True) as store:
        store.require_intact()  # like run: never continue from an altered store (docs/records.md)
        actor = campaign.manifest.operator.id
        where: dict = {}

        def audit(question, answer, accepted, message):
            # written before the answer is acted on (accepted None: received); a refused answer
            # gets a guide_refused entry after it, with the reason
            action = "guide_refused" if accepted is False else "guide_answer"
            store.audit(actor, action, {**where, "prompt": question, "answer": answer, "message": message})

        prompter = Prompter(LineSource(stdin, tty=tty), screen.say, audit,
                            status=lambda: screen.status(status_rows(store, plans)))
        op = GuidedOperator(campaign, store, screen, prompter, watcher, plans)
        op.where = where
        info = resume_info(campaign, store, plans)
        screen.say(info.message, "note")
        store.audit(actor, "guide_session", {"event": "resume" if info.resumed else "start", "next": info.next,
                                             "watch": str(watch) if watch else None, "plain": plain})
        old_hup = _on_hangup()
        old_int = _ctrl_c_works() if tty else None
        try:
            while True:
                try:
                    report = run_campaign(campaign, store, op, on_step=op.after_step)
                    where.clear()
                    where["context"] = "campaign end"
                    screen.summary(report, *_decisions(store, plans, report))
                    store.audit(actor, "guide_session", {"event": "complete", "outcome": report.outcome})
                    offer_report(campaign, prompter, screen, undo=op._undo_session)
                    break
                except Rewind as rw:
                    screen.say(rw.message, "note")
        except ScriptedAnswerError as exc:
            store.audit(actor, "guide_stop", {**where, "reason": f"refused scripted answer: {exc.message}"})
            screen.say(f"Stopped{_at(where)}: an answer from standard input was refused. Everything acknowledged "
                       f"is in the store; fieldcal guide {folder} resumes here.", "note")
            raise
        except (RunStopped, QuitRequested, EndOfInput) as exc:
            reason = (exc.reason if isinstance(exc, RunStopped) else
                      "quit by the operator" if isinstance(exc, QuitRequested) else "the input ended")
            store.audit(actor, "guide_stop", {**where, "reason": reason})
            screen.say(f"Stopped{_at(where)} ({reason}). Everything acknowledged is in the store; "
                       f"fieldcal guide {folder} resumes here.", "note")
        except Hangup:
            store.audit(actor, "guide_stop", {**where, "reason": "the terminal closed (SIGHUP)"})
            try:
                screen.say(f"Stopped{_at(where)} (the terminal closed). Everything acknowledged is in the store; "
                           f"fieldcal guide {folder} resumes here.", "note")
            except (OSError, ValueError):
                pass  # nobody is there to read it: the audit trail has it
            return 129
        except BrokenPipeError:  # the reader of the output went away (| head): a clean stop, exit 0
            store.audit(actor, "guide_stop", {**where, "reason": "the output was closed"})
            raise
        except KeyboardInterrupt:
            try:
                store.audit(actor, "guide_stop", {**where, "reason": "interrupted (Ctrl-C)"})
            finally:
                screen.say("")  # off the prompt line
                screen.say(f"Interrupted. Everything acknowledged is in the store; fieldcal guide {folder} "
                           "resumes here.", "note")
            return 130
        finally:
            if old_hup is not None:
                signal.signal(signal.SIGHUP, old_hup)
            if old_int is not None:
                signal.signal(signal.SIGINT, old_int)
            if checkpoint_signer is not None:
                _checkpoint(store, checkpoint_signer, screen)
    return 0


def _checkpoint(store, signer, screen) -> None:
    """Sign the audit head at the end of the session, as run --checkpoint-key does."""

    stmt = write_checkpoint(store, signer)
    try:
        if stmt:
            screen.say(f"Checkpoint: audit entry {stmt['seq']} signed by key {signer.key_id} ({signer.name}).", "note")
    except (OSError, ValueError):
        pass  # the terminal is gone (SIGHUP): the checkpoints file has it


def _ctrl_c_works():
    """At a terminal, Ctrl-C must stop the session cleanly even when fieldcal was started with
    SIGINT ignored (a background job, nohup, some CI runners): restore Python's handler.
    Returns the previous handler, or None when nothing was changed."""
    try:
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            return None
        return signal.signal(signal.SIGINT, signal.default_int_handler)
    except (ValueError, AttributeError, OSError):  # not the main thread
        return None


class Hangup(Exception):
    """The terminal went away (SIGHUP: a closed SSH session)."""


def _on_hangup():
    """Turn SIGHUP into Hangup (a clean, recorded stop); the previous handler, or None."""
    def handler(signum, frame):
        raise Hangup()
    try:
        return signal.signal(signal.SIGHUP, handler)
    except (ValueError, AttributeError, OSError):  # not the main thread, or no SIGHUP here
        return None


def _at(where: dict) -> str:
    if where.get("step"):
        return f" at {where['procedure']}: {where['step']}"
    return f" at the {where['context']}" if where.get("context") else ""


def _decisions(store, plans, report) -> tuple[list[str], list[str]]:
    deviations, excluded = [], []
    carried: dict[str, list[str]] = {}
    for loaded, _, steps in plans:
        for s in steps:
            dev = report.details.get(loaded.name, {}).get(s["id"], {}).get("deviation")
            if dev and dev.get("carried_from"):
                carried.setdefault(dev["carried_from"], []).append(s["id"])
    for loaded, _, steps in plans:
        for s in steps:
            dev = report.details.get(loaded.name, {}).get(s["id"], {}).get("deviation")
            if dev and not dev.get("carried_from"):
                also = carried.get(s["id"], []) + carried.get(f"{loaded.name}: {s['id']}", [])
                deviations.append(f"{loaded.name}: {s['id']}: {dev['reason']} ({dev['actor']})"
                                  + (f"; carried by {', '.join(also)}" if also else ""))
            if exclude_key(s) is not None:
                for p, why in exclusions(store, loaded.name, s["id"]).items():
                    excluded.append(f"{loaded.name}: {s['id']}: {p}: {why}")
    return deviations, excluded


def offer_report(campaign, prompter, screen, undo=None) -> None:
    """Offer to write the report and sign it. ``undo`` (the session's undo of its last import)
    is accepted at the first question."""

    def parse(t):
        if undo is not None and t.strip().lower() == "undo":
            undo()  # raises Rewind (the session runs again from that measure step) or InputError
        return parse_yes_no(t)
    if not prompter.ask("Write the report now? (Y/n)", parse, default="y",
                        help="y writes the report (and offers to sign it), n not now; or: undo (take back the "
                             "last import of this session: the steps from its measure step on run again), "
                             "status, quit"):
        screen.say(f"No report written; fieldcal guide {campaign.folder} offers it again.", "note")
        return
    signer, meaning = ask_signer(campaign, prompter, screen)
    try:
        res = write_report(campaign.folder, signer=signer, meaning=meaning, actor=campaign.manifest.operator.id)
    except FieldcalError as exc:
        screen.say(f"the report could not be written: {exc.one_line()}" + (f" ({exc.hint})" if exc.hint else ""),
                   "error")
        return
    screen.say(f"Report written: {res.path} (report id {res.report_id}, verdict {res.verdict_text or res.verdict})",
               "ok")
    if res.sig_path is not None:
        screen.say(f"Signed ({meaning}) by {signer.name}, key {res.key_id}: {res.sig_path}", "ok")


def ask_signer(campaign, prompter, screen):
    """(Signer, meaning) when the operator signs now, else (None, None)."""
    have = {k.id: k for k in keys.list_keys()}
    if not have:
        screen.say(f"No signing key in {keys.key_folder()}: the report is written unsigned "
                   "(make a key with fieldcal keys, then sign the report).", "warn")
        return None, None
    if not prompter.yes_no("Sign it now?"):
        return None, None
    default = campaign.manifest.operator.id if campaign.manifest.operator.id in have else next(iter(have))

    def parse_key(t):
        if t not in have:
            raise InputError(f"no key {t!r}; keys: {', '.join(have)}")
        return have[t]
    info = prompter.ask("Signing key", parse_key, default=default)
    meaning = prompter.ask(f"Meaning of the signature ({'/'.join(info.meanings)})",
                           parse_choice({m[0]: m for m in info.meanings}), default=info.meanings[0])
    env = os.environ.get("FIELDCAL_PASSPHRASE")
    if env is not None:  # as everywhere else: the environment, for unattended and piped sessions
        try:
            return keys.load_signer(info.id, env), meaning
        except FieldcalError as exc:
            screen.say(f"FIELDCAL_PASSPHRASE: {exc.one_line()}: the report is written unsigned.", "error")
            return None, None
    if not getattr(prompter.source, "tty", True):
        screen.say("No terminal to ask the passphrase at and FIELDCAL_PASSPHRASE is not set: the report is "
                   "written unsigned (sign it with fieldcal sign).", "warn")
        return None, None
    for _ in range(3):
        passphrase = prompter.secret(f"Passphrase of key {info.id}: ")
        try:
            return keys.load_signer(info.id, passphrase), meaning
        except FieldcalError as exc:
            screen.say(exc.one_line(), "error")
    screen.say("Three wrong passphrases: the report is written unsigned.", "warn")
    return None, None
