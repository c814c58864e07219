"""`fieldcal guide`: the guided, resumable session at the tracker."""

from __future__ import annotations

from typing import Optional

import typer

from fieldcal.cli._output import closed_pipe_stops


def register(app: typer.Typer) -> None:
    app.command("guide")(guide_command)


def guide_command(
    folder: str = typer.Argument(..., help="The campaign folder (campaign.yaml inside)."),
    watch: Optional[str] = typer.Option(None, "--watch",
                                        help="Import export files as the tracker software drops them in this folder."),
    plain: bool = typer.Option(False, "--plain",
                               help="Line-by-line output, no colour or panels (also with NO_COLOR or without a tty)."),
    checkpoint_key: Optional[str] = typer.Option(None, "--checkpoint-key", help="When the session ends, sign "
                                                 "the audit head with this key (the operator's) into "
                                                 "fieldcal.db.checkpoints."),
    key_dir: Optional[str] = typer.Option(None, "--key-dir", help="Folder of the keys."),
) -> None:
    """Walk the operator through the campaign's procedures, one step at a time.

    Each step shows its instruction, the station, what the tracker must see, the level
    requirement and a table of the points by round. Give exports by path (Tab completes), or
    let --watch pick them up; type a missed point as NAME X Y Z (mm) and a level as two tilt
    angles. Results show as soon as their data is complete; a failed tolerance offers
    remeasure, exclude a point, accept with a reason, or stop. status, help and quit work at
    every prompt. undo at a measure prompt takes back the station's last import; at the set-up
    prompt, the report offer, or a station with no imports it takes back the last import of
    this session even after its step computed, and the steps from that measure step run
    again. Every answer goes to the audit trail; a session that is stopped, killed, closed
    (SIGHUP) or whose input ends resumes where it stopped. Without a tty, answers are read
    line by line from standard input.

    Example: fieldcal guide HULL-3 --watch /mnt/tracker/exports
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.guide.session import run_guide

    closed_pipe_stops()  # a session whose reader left stops (recorded), as at a closed terminal

    signer = None
    if checkpoint_key is not None:  # the passphrase asked (or read from the environment) first
        from fieldcal.cli.report import _signer

        signer = _signer(checkpoint_key, key_dir)
    code = run_guide(folder, watch=watch, plain=plain, checkpoint_signer=signer)
    if code:
        raise typer.Exit(code)
