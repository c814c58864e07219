"""`fieldcal report`, `fieldcal sign`, `fieldcal verify` and `fieldcal keys new/list/export`."""

from __future__ import annotations

import os
import sys
from typing import List, Optional

import typer

from fieldcal.errors import InputError

PASSPHRASE_ENV = "FIELDCAL_PASSPHRASE"

keys_app = typer.Typer(help="Signing keys: one Ed25519 key per person, the private key "
                       "encrypted with a passphrase.\n\nExample: fieldcal keys new --id jqi "
                       "--name \"Jane Q. Inspector\"", no_args_is_help=True, rich_markup_mode=None)


def register(app: typer.Typer) -> None:
    app.command("report")(report_command)
    app.command("sign")(sign_command)
    app.command("verify")(verify_command)
    app.command("drop-unrecorded")(drop_unrecorded_command)
    app.add_typer(keys_app, name="keys")


def _passphrase(what: str, confirm: bool = False) -> str:
    env = os.environ.get(PASSPHRASE_ENV)
    if env is not None:
        return env
    if not sys.stdin.isatty():
        raise InputError(f"no passphrase for {what}: no terminal to ask at and {PASSPHRASE_ENV} is not set",
                         hint=f"run it at a terminal, or set {PASSPHRASE_ENV} for unattended use")
    return typer.prompt(f"Passphrase for {what}", hide_input=True, confirmation_prompt=confirm)


def _err(text: str) -> None:
    typer.echo(text, err=True)


def report_command(
    folder: str = typer.Argument(..., help="The campaign folder (campaign.yaml and fieldcal.db)."),
    out: Optional[str] = typer.Option(None, "-o", "--out", help="The .xlsx to write "
                                      "(default: DIR/reports/REPORT-ID.xlsx)."),
    template: Optional[str] = typer.Option(None, "--template", help="A report template YAML "
                                           "(company, logo, cover fields); see templates/."),
    sign: Optional[str] = typer.Option(None, "--sign", help="Sign at once with this key "
                                       "(name or key id); the Signature sheet shows it."),
    meaning: Optional[str] = typer.Option(None, "--meaning", help="prepared, reviewed or approved (with --sign)."),
    supersedes: Optional[str] = typer.Option(None, "--supersedes", help="Report id this amended report replaces."),
    reason: Optional[str] = typer.Option(None, "--reason", help="Why (required with --supersedes)."),
    key_dir: Optional[str] = typer.Option(None, "--key-dir",
                                          help="Folder of the keys (default: the user's config folder)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Write the campaign's report as an .xlsx rendered from the store: summary and decision
    rules, fields, consistency with chart, fits, observations, audit trail and signature.

    The file is written to a temp file, fsynced and renamed; the event goes to the audit trail.

    Example: fieldcal report HULL-3 -o hull3.xlsx --sign jqi --meaning prepared
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.report.writer import write_report

    signer = None
    if sign is not None:
        if meaning is None:
            raise InputError("--sign needs --meaning prepared|reviewed|approved")
        signer = _signer(sign, key_dir)
    elif meaning is not None:
        raise InputError("--meaning is only used with --sign KEY")
    res = write_report(folder, out, template, signer, meaning, supersedes, reason)
    info = {"report": str(res.path), "report_id": res.report_id, "campaign": res.campaign,
            "verdict": res.verdict, "sha256": res.sha256, "content_sha256": res.content_sha256,
            "signature": str(res.sig_path) if res.sig_path else None, "key_id": res.key_id,
            "supersedes": res.supersedes, "verdict_text": res.verdict_text or res.verdict.upper()}
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        return print_json(info)
    typer.echo(f"wrote {res.path}: report {res.report_id}, campaign {res.campaign}, "
               f"verdict {res.verdict_text or res.verdict.upper()}")
    if res.sig_path:
        typer.echo(f"signed ({meaning}) by {signer.name}, key {signer.key_id}: {res.sig_path}")


def _signer(ref: str, key_dir):
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.report.keys import find_key, load_signer

    info, _ = find_key(ref, key_dir)
    return load_signer(ref, _passphrase(f"key {info.id} ({info.name}, {info.key_id})"), key_dir)


def sign_command(
    report: str = typer.Argument(..., help="The report .xlsx."),
    key: str = typer.Option(..., "--key", help="Your key (name or key id)."),
    meaning: str = typer.Option(..., "--meaning", help="prepared, reviewed or approved."),
    supersedes: Optional[str] = typer.Option(None, "--supersedes", help="Report id this one replaces."),
    reason: Optional[str] = typer.Option(None, "--reason", help="Why (required with --supersedes, and to "
                                          "approve a report whose verdict is FAIL)."),
    campaign: Optional[str] = typer.Option(None, "--campaign", help="The campaign folder "
                                           "(default: the folder above the report with fieldcal.db)."),
    key_dir: Optional[str] = typer.Option(None, "--key-dir", help="Folder of the keys."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Add a detached signature to REPORT.sig.json (e.g. QA's approval after the operator's
    preparation) and record it in the campaign's audit trail. The report's own Signature sheet
    shows only the signatures made when it was written.

    Example: fieldcal sign HULL-3/reports/FC-1A2B3C4D5E6F7A8B.xlsx --key qa-lee --meaning approved
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.report.signing import sign_report
    from fieldcal.report.verify import four_eyes_of

    signer = _signer(key, key_dir)
    sp, info = sign_report(report, signer, meaning, campaign, supersedes, reason)
    warnings = four_eyes_of(sp)
    for w in warnings:
        _err(f"warning: {w}")
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        return print_json({"signature": str(sp), "key_id": signer.key_id, "name": signer.name,
                           "meaning": meaning, **info, "warnings": warnings})
    typer.echo(f"signed {report} ({meaning}) by {signer.name}, key {signer.key_id}, at "
               f"{info['signed_at']}: {sp}")
    _err("note: this is a detached signature; the report's Signature sheet shows only the "
         "signatures made when it was written (fieldcal verify lists them all)")


def verify_command(
    report: str = typer.Argument(..., help="The report .xlsx (its signatures: REPORT.sig.json)."),
    keyring: Optional[str] = typer.Option(None, "--keyring", help="The QA keyring (YAML) of trusted keys."),
    campaign: Optional[str] = typer.Option(None, "--campaign", help="Also check that the signed "
                                           "audit head is in this campaign's store."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Check every signature of a report: the file is unchanged (bytes and cells), each
    signature is valid, its key trusted at signing time and allowed that meaning.

    Exit 0 only when all is well; exit 1 with each problem otherwise.

    Example: fieldcal verify HULL-3/reports/FC-1A2B3C4D5E6F7A8B.xlsx --keyring qa-keyring.yaml
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.report.keyring import load_keyring
    from fieldcal.report.verify import verify_report

    ring = load_keyring(keyring) if keyring else None
    v = verify_report(report, ring, campaign)
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        print_json(v.to_json())
    else:
        for s in v.signatures:
            claim = f"{s.meaning or '?'} by {s.name or '?'} (key {s.key_id or '?'}) at {s.signed_at or '?'}"
            typer.echo(f"ok  {claim}" if s.valid else f"BAD claims (unverified): {claim}")
        for p in v.problems:
            _err(f"problem: {p}")
        for w in v.warnings:
            _err(f"warning: {w}")
        for n in v.notes:
            _err(f"note: {n}")
        typer.echo(f"{report}: {'VALID' if v.valid else 'NOT VALID'} (SHA-256 {v.report_sha256})")
        if not v.valid:
            typer.echo("do not rely on this report until the problems above are resolved", err=True)
    if not v.valid:
        raise typer.Exit(1)


def drop_unrecorded_command(
    report: str = typer.Argument(..., help="The report .xlsx (its signatures: REPORT.sig.json)."),
    campaign: Optional[str] = typer.Option(None, "--campaign", help="The campaign folder "
                                           "(default: the folder above the report with fieldcal.db)."),
    reason: Optional[str] = typer.Option(None, "--reason", help="Why (kept in the audit trail)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Remove from REPORT.sig.json every signature the campaign's audit trail does not
    record (left by an interrupted signing, or made outside fieldcal). The removal is
    recorded in the audit trail first; recorded signatures are never touched.

    Example: fieldcal drop-unrecorded HULL-3/reports/FC-1A2B3C4D5E6F7A8B.xlsx
    """
    from fieldcal.report.signing import drop_unrecorded
    from fieldcal.report.writer import _os_user

    dropped = drop_unrecorded(report, campaign, _os_user(), reason)
    if as_json:
        from fieldcal.cli._output import print_json

        return print_json({"report": report, "dropped": dropped})
    if not dropped:
        typer.echo(f"{report}: every signature is recorded in the audit trail; nothing dropped")
    for d in dropped:
        typer.echo(f"dropped signature {d['n']}: {d['meaning'] or '?'} by key {d['key_id'] or '?'} "
                   f"at {d['signed_at'] or '?'} (not in the audit trail)")


@keys_app.command("new")
def keys_new_command(
    id: str = typer.Option(..., "--id", help="Key name, e.g. your initials; never reused."),
    name: str = typer.Option(..., "--name", help="Your printed name, as shown on reports."),
    meanings: str = typer.Option("prepared,reviewed,approved", "--meanings", help="Meanings this key may sign."),
    dir: Optional[str] = typer.Option(None, "--dir", help="Key folder (default: $XDG_CONFIG_HOME/fieldcal/keys)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Make an Ed25519 key pair; the private key is encrypted with a passphrase (asked, or
    FIELDCAL_PASSPHRASE for unattended use) and stored with file mode 0600.

    Example: fieldcal keys new --id jqi --name "Jane Q. Inspector" --meanings prepared
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.report.keys import check_new_passphrase, new_key

    passphrase = _passphrase(f"the new key {id}", confirm=True)
    check_new_passphrase(passphrase)
    info = new_key(id, name, passphrase, meanings, dir)
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        return print_json(_key_json(info))
    typer.echo(f"key {info.id} ({info.name}): key id {info.key_id}, may sign "
               f"{', '.join(info.meanings)}; stored in {info.path}")
    typer.echo(f"give QA its keyring entry: fieldcal keys export {info.id} > {info.id}.keyring.yaml")


def _key_json(k) -> dict:
    return {"id": k.id, "name": k.name, "key_id": k.key_id, "meanings": list(k.meanings),
            "created_at": k.valid_from, "path": k.path}


@keys_app.command("list")
def keys_list_command(
    dir: Optional[str] = typer.Option(None, "--dir", help="Key folder."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """List your signing keys (name, printed name, key id, meanings, created).

    Example: fieldcal keys list
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.report.keys import key_folder, list_keys

    ks = list_keys(dir)
    if as_json:
        # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
        from fieldcal.cli._output import print_json

        return print_json({"folder": str(key_folder(dir)), "keys": [_key_json(k) for k in ks]})
    if not ks:
        typer.echo(f"no keys in {key_folder(dir)}; make one: fieldcal keys new --id ID --name NAME")
    for k in ks:
        typer.echo(f"{k.id:16} {k.key_id}  {k.name}  [{', '.join(k.meanings)}]  created {k.valid_from}")


@keys_app.command("export")
def keys_export_command(
    ids: List[str] = typer.Argument(..., help="Key names (or key ids) to export."),
    dir: Optional[str] = typer.Option(None, "--dir", help="Key folder."),
) -> None:
    """Print a keyring (YAML) with these public keys, for QA to review and trust.

    Example: fieldcal keys export jqi > keyring.yaml
    """
    # lazy import (start-up time): `fieldcal --help` loads only typer and fieldcal.errors
    from fieldcal.report.keys import export_keyring, find_key

    typer.echo(export_keyring([find_key(i, dir)[0] for i in ids]), nl=False)
