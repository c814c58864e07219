"""`fieldcal campaign ...`, `fieldcal run` and `fieldcal batch`."""

from __future__ import annotations

import sys
from typing import List, Optional

import typer

from fieldcal.errors import InputError

campaign_app = typer.Typer(help="Campaign folders: campaign.yaml and the fieldcal.db store.\n\n"
                           "Example: fieldcal campaign status HULL-3", no_args_is_help=True, rich_markup_mode=None)


def register(app: typer.Typer) -> None:
    app.add_typer(campaign_app, name="campaign")
    app.command("run")(run_command)
    app.command("batch")(batch_command)


@campaign_app.command("new")
def new_command(folder: str = typer.Argument(..., help="The campaign folder to create.")) -> None:
    """Write a commented campaign.yaml template and an exports/ folder.

    Example: fieldcal campaign new HULL-3
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.campaigns import new_campaign

    path = new_campaign(folder)
    typer.echo(f"wrote {path}; edit it, put the exports in {path.parent / 'exports'}, then: fieldcal run {folder}")


@campaign_app.command("status")
def status_command(
    folder: str = typer.Argument(..., help="The campaign folder."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Show every step of the campaign with its latest outcome, the overall verdict and the
    published fields with their coordinates.

    Example: fieldcal campaign status HULL-3
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.campaigns import status

    campaign, rows, points, verdict = status(folder)
    fields = {k: len(v) for k, v in points.items()}
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.app.campaigns import published_uncertainty
        from fieldcal.cli._output import print_json

        print_json({"campaign": campaign.manifest.campaign, "fields": fields,
                    "uncertainty": published_uncertainty(folder),
                    "steps": [r.status_json() for r in rows], "verdict": verdict.text, "outcome": verdict.outcome,
                    "accepted_deviations": verdict.accepted, "coordinates": points})
        return
    # lazy import (start-up time): rich only when output is rendered for a person
    from rich.table import Table

    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.cli._output import console, outcome_style

    t = Table(title=f"Campaign {campaign.manifest.campaign}: {campaign.manifest.site}")
    for c in ("procedure", "step", "kind", "outcome", "message"):
        t.add_column(c, overflow="fold")
    for r in rows:
        st = outcome_style(r.outcome) or "dim"
        t.add_row(r.procedure, r.id, r.kind, f"[{st}]{r.outcome}[/{st}]", r.message)
    out = console()
    out.print(t)
    out.print("fields: " + (", ".join(f"{k} ({v} points)" for k, v in fields.items()) or "none published yet"))
    if any(points.values()):
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli.render import render_fields

        render_fields(points, out)
    st = outcome_style(verdict.outcome) or "bold"   # incomplete has no colour of its own
    out.print(f"overall: [{st}]{verdict.text}[/{st}]")


@campaign_app.command("verify")
def verify_command(
    folder: str = typer.Argument(..., help="The campaign folder."),
    keyring: Optional[str] = typer.Option(None, "--keyring", help="The QA keyring: signed "
                                          "checkpoints must be signed by keys in it."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Check the store: SQLite integrity_check, foreign keys, the schema and its triggers,
    raw blobs, every record against the audit chain, and the chain against its anchors (the
    head file and the signed checkpoints beside the store). Opens the store read-only.

    Exit 1 when anything is wrong.

    Example: fieldcal campaign verify HULL-3 --keyring qa-keyring.yaml
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors; and
    # store_check, not app.campaigns: verify needs no pydantic, numpy or step kinds
    from fieldcal.app.store_check import verify
    from fieldcal.report.keyring import load_keyring

    name, problems, info = verify(folder, load_keyring(keyring) if keyring else None)
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json({"campaign": name, "valid": not problems, "problems": problems, **info})
    else:
        if problems:
            for p in problems:
                typer.echo(f"problem: {p}", err=True)
        else:
            typer.echo(f"ok: {name}: integrity_check ok, {info['audit_entries']} audit entries "
                       f"chain ok (head {info['audit_head'][:16]}), {info['imports']} imports, "
                       f"{info['observations']} observations")
        cps = info["checkpoints"]
        if cps:
            last = cps[-1]
            typer.echo(f"{len(cps)} signed checkpoint(s); the last: entry {last['seq']} by key "
                       f"{last['key_id']} ({last['signer']}) at {last['at']}"
                       + ("" if keyring else " (keys not checked: pass --keyring)"))
        if info["head_file"] is None and not cps:
            typer.echo("note: no head file and no signed checkpoint beside the store: removal of "
                       "the newest records cannot be detected", err=True)
    if problems:
        raise typer.Exit(1)


@campaign_app.command("checkpoint")
def checkpoint_command(
    folder: str = typer.Argument(..., help="The campaign folder."),
    key: str = typer.Option(..., "--key", help="Your key (name or key id)."),
    key_dir: Optional[str] = typer.Option(None, "--key-dir", help="Folder of the keys."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Sign the campaign's audit head into fieldcal.db.checkpoints, so that removing records
    or rewriting the chain afterwards shows in fieldcal campaign verify (keep a copy of the
    checkpoints elsewhere too). fieldcal report --sign and fieldcal sign do this themselves.

    Example: fieldcal campaign checkpoint HULL-3 --key jqi
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.campaigns import checkpoint
    from fieldcal.cli.report import _signer

    stmt = checkpoint(folder, _signer(key, key_dir))
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        return print_json(stmt)
    typer.echo(f"checkpoint: audit entry {stmt['seq']} ({stmt['head'][:16]}) signed by key "
               f"{stmt['key_id']} at {stmt['at']}")


@campaign_app.command("accept-history")
def accept_history_command(
    folder: str = typer.Argument(..., help="The campaign folder."),
    reason: str = typer.Option(..., "--reason", help="Why the lost records are accepted (kept in the audit trail)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """After restoring an older fieldcal.db on purpose: record in the audit trail that the
    newer records are accepted as lost (with the reason and what the anchors said), and move
    the head file and the checkpoints naming them aside (kept as *.retired-TIME). Refused
    while the store has any other problem.

    Example: fieldcal campaign accept-history HULL-3 --reason "disk failed, restored Monday's backup"
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.campaigns import accept_history
    from fieldcal.report.writer import _os_user

    detail = accept_history(folder, reason, _os_user())
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        return print_json({"accepted": bool(detail), **detail})
    if not detail:
        typer.echo(f"{folder}: the store holds every anchored entry; nothing to accept")
        return
    for p in detail["problems"]:
        typer.echo(f"accepted: {p}")
    typer.echo(f"retired: {', '.join(detail['retired']) or 'nothing'}; recorded in the audit trail")


def run_command(
    folder: str = typer.Argument(..., help="The campaign folder (campaign.yaml inside)."),
    redo: Optional[List[str]] = typer.Option(None, "--redo", help="Redo this step (id or PROCEDURE:STEP); repeatable."),
    checkpoint_key: Optional[str] = typer.Option(None, "--checkpoint-key", help="At the end, sign "
                                                 "the audit head with this key (the operator's) into "
                                                 "fieldcal.db.checkpoints."),
    key_dir: Optional[str] = typer.Option(None, "--key-dir", help="Folder of the keys."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Run the campaign's procedures end to end without prompts; resumable.

    Finished steps are not redone unless asked with --redo. Exit 1 if any acceptance fails,
    or if the store was altered (nothing is recomputed from an altered store).

    Example: fieldcal run HULL-3 --json
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.campaigns import run
    from fieldcal.procedure.run import outcome_exit_code

    signer = None
    if checkpoint_key is not None:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli.report import _signer

        signer = _signer(checkpoint_key, key_dir)
    report = run(folder, redo=tuple(redo or ()), checkpoint_signer=signer)
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json(report.to_json())
    else:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli import _closed_pipe
        from fieldcal.cli.render import render_run

        try:
            render_run(report)
        except BrokenPipeError:
            _closed_pipe()  # the reader left (| head): the exit code still says how the checks went
    code = outcome_exit_code(report.outcome)
    if code:
        raise typer.Exit(code)


def batch_command(
    folders: List[str] = typer.Argument(..., help="Campaign folders to reprocess."),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, max=64, help="Campaigns processed at once."),
    report: bool = typer.Option(False, "--report", help="Also write each campaign's report, in the "
                                "worker that ran it, to DIR/reports/REPORT-ID.xlsx (as fieldcal report)."),
    sign: Optional[str] = typer.Option(None, "--sign", help="Sign every report with this key (name or "
                                       "key id); needs --report and --meaning. The passphrase comes from "
                                       "FIELDCAL_PASSPHRASE or is asked once."),
    meaning: Optional[str] = typer.Option(None, "--meaning", help="prepared, reviewed or approved (with --sign)."),
    key_dir: Optional[str] = typer.Option(None, "--key-dir",
                                          help="Folder of the keys (default: the user's config folder)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Reprocess many campaigns; one campaign's failure never stops the others.

    With --report each campaign's report goes to its own folder, DIR/reports/REPORT-ID.xlsx
    (REPORT.xlsx.sig.json beside it with --sign), written and signed by the worker that ran the
    campaign; the key is unlocked once, before the workers start. A worker that dies costs only
    its campaign (reported as an error); workers end when batch ends. One summary at the end, a
    progress bar on a terminal. Exit 1 if any campaign failed or could not be run.

    Example: fieldcal batch campaigns/* --jobs 2 --report --sign jqi --meaning prepared
    """

    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.app.batch import BatchReport, batch

    opts = None
    if sign is not None or meaning is not None:
        if not report:
            raise InputError("--sign and --meaning are used with --report", hint="add --report")
        if sign is None or meaning is None:
            raise InputError("--sign needs --meaning prepared|reviewed|approved, and --meaning needs --sign KEY")
    if report:
        passphrase = None
        if sign is not None:
            # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
            from fieldcal.cli.report import _passphrase
            from fieldcal.report.keys import check_meaning, find_key

            info, _ = find_key(sign, key_dir)
            check_meaning(info.meanings, meaning, info.key_id)
            passphrase = _passphrase(f"key {info.id} ({info.name}, {info.key_id})")
        opts = BatchReport(sign, meaning, key_dir, passphrase)
    if not sys.stderr.isatty():
        results = batch(folders, jobs=jobs, report=opts)
    else:
        # lazy import (start-up time): rich only when output is rendered for a person
        from rich.progress import Progress

        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import console

        with Progress(console=console(stderr=True), transient=True, auto_refresh=False) as prog:
            task = prog.add_task("campaigns", total=len(folders))
            prog.refresh()
            results = batch(folders, jobs=jobs, report=opts,
                            on_done=lambda r: (prog.advance(task), prog.refresh()))
    bad = [r for r in results if r.outcome in ("fail", "error")]
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json({"campaigns": [r.__dict__ for r in results], "failed": len(bad), "total": len(results)})
    else:
        # lazy import (start-up time): rich only when output is rendered for a person
        from rich.table import Table

        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import console, outcome_style

        t = Table(title=f"Batch: {len(results)} campaigns, {len(bad)} failed")
        cols = ("folder", "campaign", "outcome", "seconds", "message") + (("report",) if report else ())
        for c in cols:
            t.add_column(c, overflow="fold")
        for r in results:
            st = outcome_style(r.outcome)
            t.add_row(r.folder, r.campaign, f"[{st}]{r.outcome}[/{st}]", f"{r.seconds:.2f}", r.message,
                      *((r.report or "-",) if report else ()))
        console().print(t)
    if bad:
        raise typer.Exit(1)
