"""Writing a report: the campaign store gathered (data.py), rendered as an .xlsx (workbook.py)
and saved atomically, with its audit entry and, when a signer is given, its signature
(signing.py); the demo's throw-away key (docs/report.md, docs/records.md).

    write_report(folder, out=None, template=None, signer=None, meaning=None, ...)
    demo_sign(folder) -> (report_path, sig_path, key_id)
"""

from __future__ import annotations

import getpass
import hashlib
import secrets
import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

from fieldcal.campaign.folder import REPORT_DIR, STORE
from fieldcal.errors import InputError
from fieldcal.fileio import atomic_write
from fieldcal.report import contents, keys, signing
from fieldcal.report.checkpoints import write_checkpoint
from fieldcal.report.compose import render
from fieldcal.report.data import gather, report_id_for
from fieldcal.report.keys import check_meaning
from fieldcal.report.signing import sig_path_for
from fieldcal.report.template import load_branding
from fieldcal.report.workbook import save
from fieldcal.store import Store
from fieldcal.store.audit import canonical_json, utc_now, whole_seconds


@dataclass(frozen=True)
class ReportResult:
    path: Path
    report_id: str
    campaign: str
    verdict: str
    sha256: str
    content_sha256: str
    sig_path: Path | None = None
    key_id: str | None = None
    supersedes: str | None = None
    verdict_text: str = ""   # 'PASS with 1 accepted deviation' (fieldcal.procedure.verdict)


def default_path(folder, report_id: str) -> Path:
    return Path(folder) / REPORT_DIR / f"{report_id}.xlsx"


def render_to(folder, out, template=None, supersedes=None, reason=None, signatures=None,
              with_content=False):
    """Gather, render and save; returns (ReportData, path), and the report's content digest
    (computed while writing) with ``with_content``. No audit entry, no signature."""


    data = gather(folder, supersedes=supersedes, reason=reason)
    if template is None and data.extra.get("report_config", {}).get("template"):
        template = Path(folder) / str(data.extra["report_config"]["template"])
    branding = load_branding(template)
    sigs = signatures(data) if callable(signatures) else (signatures or [])
    data = replace(data, report_id=report_id_for(data.campaign, data.basis_head, supersedes, reason,
                                                 rendering=_rendering(data, branding, sigs)))
    path = Path(out) if out is not None else default_path(folder, data.report_id)
    if path.suffix.lower() != ".xlsx":
        raise InputError("the report file must end in .xlsx", context=str(path))

    if path.exists() and sig_path_for(path).exists():
        raise InputError("this report is signed: it is not replaced", context=str(path),
                         hint="write to another file with -o, or amend it with --supersedes ID --reason TEXT")
    book = render(data, branding, sigs)
    save(book, path)
    return (data, path, book.content()) if with_content else (data, path)


def _rendering(data, branding, sigs) -> str:
    """A digest of what the report shows besides the store's state (docs/report.md):
    campaign.yaml, the recipes, the software version, the template and the signatures
    shown; part of the report id, so different renderings never share an id."""


    logo = ""
    if branding.logo is not None:
        try:
            logo = hashlib.sha256(Path(branding.logo).read_bytes()).hexdigest()
        except OSError:
            logo = str(branding.logo)
    parts = ["fieldcal-rendering/v1", data.manifest_sha256,
             [[p.name, p.version, p.sha256, p.run_sha256] for p in data.procedures],
             data.tool_version, [branding.company, branding.title, logo,
                                 [list(kv) for kv in branding.cover_fields], branding.footer],
             [dict(s) for s in sigs]]
    return hashlib.sha256(canonical_json(parts).encode("utf-8")).hexdigest()


def write_report(folder, out=None, template=None, signer=None, meaning=None,
                 supersedes=None, reason=None, actor=None) -> ReportResult:
    """Write the report of the campaign in ``folder``; with ``signer`` (a keys.Signer) the
    Signature sheet shows the signature and those exact bytes are signed at once."""

    visible = []
    signed_at = None
    written_at = utc_now()  # one instant for the audit entry and the signature
    if signer is not None:
        check_meaning(signer.meanings, meaning, signer.key_id)
        signed_at = whole_seconds(written_at)
        visible = [{"meaning": meaning, "name": signer.name, "signer": signer.id,
                    "key_id": signer.key_id, "signed_at": signed_at}]
    data, path, content = render_to(folder, out, template, supersedes, reason, visible,
                                    with_content=True)
    if signer is not None:
        try:
            signing.check_approval(meaning, data.verdict, reason, str(path))
        except Exception:
            path.unlink(missing_ok=True)  # not left behind as if it had been written
            raise
    sha = contents.file_sha256(path)
    detail = {"report_id": data.report_id, "file": path.name, "sha256": sha,
              "content_sha256": content.sha256, "basis_head": data.basis_head,
              "verdict": data.verdict, "supersedes": supersedes, "reason": reason,
              "signed_by": signer.key_id if signer else None, "meaning": meaning,
              "written_at": written_at}
    sig_path = None

    # the audit entries first, then the signature file (docs/records.md: a kill in between
    # leaves a recorded signature the file lacks, never a signature the campaign never saw)
    with Store.open(Path(folder) / STORE) as st:
        st.audit(actor or (signer.id if signer else _os_user()), "report_written", detail)
        if signer is not None:
            sig_path = signing.add_signature(
                path, signer, meaning, content=content, sha256=sha, signed_at=signed_at,
                visible=True, supersedes=supersedes, reason=reason,
                record=lambda env: st.audit(signer.id, "report_signed", signing.audit_detail(
                    data.report_id, path, sha, signer, meaning, signed_at, supersedes, reason,
                    True, env)))

            write_checkpoint(st, signer)
    return ReportResult(path, data.report_id, data.campaign, data.verdict, sha,
                        content.sha256, sig_path, signer.key_id if signer else None, supersedes,
                        data.verdict_text)


def _os_user() -> str:
    """Who wrote an unsigned report: the login running fieldcal (not the manifest's operator)."""

    try:
        return f"os:{getpass.getuser()}"
    except Exception:  # noqa: BLE001 - no login name (containers): say so rather than guess
        return "os:unknown"


def demo_sign(folder) -> tuple[Path, Path, str]:
    """Write the demo campaign's report signed with a throw-away key; a keyring beside it.

    The key is made in a temporary key folder with a generated passphrase that is never
    stored; the folder is deleted afterwards, so nobody can sign with that key again.
    Returns (report_path, sig_path, key_id); the keyring is ``folder/keyring.yaml``.
    """

    folder = Path(folder)
    key_dir = Path(tempfile.mkdtemp(prefix="fieldcal-demo-key-"))
    try:
        passphrase = secrets.token_urlsafe(24)
        info = keys.new_key("demo", "Demo Signer (throw-away demo key)", passphrase,
                            meanings=("prepared",), key_dir=key_dir)
        signer = keys.load_signer("demo", passphrase, key_dir=key_dir)
        res = write_report(folder, folder / "report.xlsx", signer=signer, meaning="prepared",
                           actor="demo")
        atomic_write(folder / "keyring.yaml", keys.export_keyring(
            [info], comment="throw-away key of fieldcal demo: trust it for this demo only"
        ).encode("utf-8"))
    finally:
        shutil.rmtree(key_dir, ignore_errors=True)
    return res.path, res.sig_path, info.key_id


__all__ = ["ReportResult", "write_report", "demo_sign", "render_to", "default_path"]
