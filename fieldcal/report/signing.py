"""Signing a report: DSSE envelopes with in-toto Statement v1 payloads, Ed25519 (docs/records.md).

``REPORT.xlsx.sig.json`` holds the signatures of one report, oldest first::

    {"format": "fieldcal-signatures/v1", "report": "FC-....xlsx",
     "envelopes": [{"payloadType": "application/vnd.in-toto+json",
                    "payload": "<base64 Statement>",
                    "signatures": [{"keyid": "<key id>", "sig": "<base64 Ed25519>"}]}, ...]}

One DSSE envelope per signature: DSSE signs one payload, and each signer's meaning, name and
time must be inside what they sign, so a QA approval made days after the operator's
"prepared" is a second envelope over the same subject (the in-toto bundle practice). The
signature is over the DSSE pre-authentication encoding
``"DSSEv1" SP len(type) SP type SP len(body) SP body``.
"""

from __future__ import annotations

import base64
import hashlib
import json
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

# the store package, not its Store: that loads sqlite3 and the schema on first use (PEP 562),
# which verifying a report without --campaign never needs (docs/startup-and-import.md)
from fieldcal import __version__, store
from fieldcal.campaign.folder import MANIFEST, STORE
from fieldcal.errors import InputError, SignatureError
from fieldcal.fileio import atomic_write
from fieldcal.report import contents
from fieldcal.report.checkpoints import write_checkpoint
from fieldcal.report.keys import check_meaning, read_json
from fieldcal.store.anchors import file_lock
from fieldcal.store.audit import canonical_json, utc_now

SIG_FORMAT = "fieldcal-signatures/v1"
PAYLOAD_TYPE = "application/vnd.in-toto+json"
STATEMENT_TYPE = "https://in-toto.io/Statement/v1"
PREDICATE_TYPE = "https://fieldcal.dev/report-signature/v1"
MAX_SIG_BYTES = 16 * 1024 * 1024  # an envelope is ~2 KB


def sig_path_for(report) -> Path:
    p = Path(report)
    return p.with_name(p.name + ".sig.json")


def pae(payload_type: str, body: bytes) -> bytes:
    t = payload_type.encode("utf-8")
    return b"DSSEv1 %d %s %d %s" % (len(t), t, len(body), body)


def statement(report_name: str, sha256: str, signer, meaning: str, signed_at: str, content,
              fields: dict, supersedes, reason, visible: bool) -> dict:
    return {
        "_type": STATEMENT_TYPE,
        "subject": [{"name": report_name, "digest": {"sha256": sha256}}],
        "predicateType": PREDICATE_TYPE,
        "predicate": {
            "signer": {"id": signer.id, "name": signer.name, "key_id": signer.key_id},
            "meaning": meaning,
            "signed_at": signed_at,
            "report_id": fields.get("Report id"),
            "content_digest": {"algorithm": "fieldcal-cells/v1", "sha256": content.sha256,
                               "sheets": content.sheets},
            "campaign": {"id": fields.get("Campaign"), "audit_head": fields.get("Audit-chain head")},
            "tool": {"name": "fieldcal", "version": __version__},
            "supersedes": supersedes,
            "reason": reason,
            "visible_on_signature_sheet": visible,
        },
    }


def envelope(stmt: dict, signer) -> dict:
    body = canonical_json(stmt).encode("utf-8")
    sig = signer.private_key.sign(pae(PAYLOAD_TYPE, body))
    return {"payloadType": PAYLOAD_TYPE, "payload": base64.b64encode(body).decode(),
            "signatures": [{"keyid": signer.key_id, "sig": base64.b64encode(sig).decode()}]}


def read_sig_file(path) -> dict:
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(str(p))
    doc = read_json(p, MAX_SIG_BYTES, "signature file", "signature file is not valid JSON")
    if not isinstance(doc, dict) or doc.get("format") != SIG_FORMAT or \
            not isinstance(doc.get("envelopes"), list):
        raise SignatureError(f"not a fieldcal signature file (expected format {SIG_FORMAT} "
                             "and a list 'envelopes')", context=str(p))
    return doc


@contextmanager
def sig_lock(report) -> Iterator[None]:
    """Exclusive lock (POSIX flock on ``REPORT.xlsx.sig.json.lock``) held from reading the
    signature file to renaming its new version in: two signers at once both keep theirs."""
    sp = sig_path_for(report)
    lock = sp.with_name(sp.name + ".lock")
    with file_lock(lock, lambda exc: SignatureError(f"cannot lock the signature file: {exc}", context=str(lock))):
        yield


def body_sha256(env: dict) -> str | None:
    """SHA-256 of an envelope's signed statement (the bytes of its payload), or None."""
    try:
        return hashlib.sha256(base64.b64decode(env["payload"], validate=True)).hexdigest()
    except (KeyError, TypeError, ValueError):
        return None


def _existing(report: Path, sha256: str) -> dict:
    """The report's signature file (or a new one), checked to be for these bytes."""
    sp = sig_path_for(report)
    if not sp.exists():
        return {"format": SIG_FORMAT, "report": report.name, "envelopes": []}
    doc = read_sig_file(sp)
    for env in doc["envelopes"]:
        try:
            subj = json.loads(base64.b64decode(env["payload"]))["subject"][0]["digest"]["sha256"]
        except (KeyError, IndexError, TypeError, ValueError, RecursionError):
            raise SignatureError("an existing signature in the file is unreadable",
                                 context=str(sp), hint="fieldcal verify says more") from None
        if subj != sha256:
            raise SignatureError("the existing signatures are for other bytes than this "
                                 "report", context=str(sp), hint="fieldcal verify REPORT")
    return doc


def _write_doc(report: Path, doc: dict) -> Path:
    sp = sig_path_for(report)
    atomic_write(sp, (json.dumps(doc, indent=1, ensure_ascii=False) + "\n").encode())
    return sp


def add_signature(report, signer, meaning: str, content=None, sha256: str | None = None,
                  signed_at: str | None = None, visible: bool = False, supersedes=None,
                  reason=None, record=None) -> Path:
    """Sign the report's exact bytes; create or extend REPORT.sig.json (atomically).

    ``record(envelope)`` (when given) is called with the new envelope, under the lock and
    before the file is written: it commits the audit entry, so a signature in the file is
    always one the campaign recorded (a kill in between leaves a recorded signature the file
    lacks, which ``verify --campaign`` names; the signer signs again)."""

    report = Path(report)
    check_meaning(signer.meanings, meaning, signer.key_id)
    sha256 = sha256 or contents.file_sha256(report)
    content = content or contents.content_digest(report)
    fields = content.signature_fields
    if not fields.get("Report id"):
        raise InputError("this workbook has no fieldcal Signature sheet with a report id",
                         context=str(report), hint="sign reports written by fieldcal report")
    with sig_lock(report):
        doc = _existing(report, sha256)
        stmt = statement(report.name, sha256, signer, meaning, signed_at or utc_now(whole_seconds=True), content,
                         fields, supersedes, reason, visible)
        env = envelope(stmt, signer)
        if any(isinstance(e, dict) and e.get("payload") == env["payload"]
               for e in doc["envelopes"]):
            return sig_path_for(report)  # this very statement (same second) is signed already
        if record is not None:
            record(env)
        doc["envelopes"].append(env)
        return _write_doc(report, doc)


def audit_detail(report_id, path, sha, signer, meaning, signed_at, supersedes, reason,
                 visible, env=None) -> dict:
    """The report_signed entry; ``statement_sha256`` names the exact signed statement, so
    the audit lookup of ``verify --campaign`` matches the whole claim (meaning included)."""
    return {"report_id": report_id, "file": Path(path).name, "sha256": sha,
            "key_id": signer.key_id, "signer": signer.id, "name": signer.name,
            "meaning": meaning, "signed_at": signed_at, "supersedes": supersedes,
            "reason": reason, "visible_on_signature_sheet": visible,
            "statement_sha256": None if env is None else body_sha256(env)}


def find_campaign(report, explicit=None) -> Path:
    """The campaign folder of a report: ``explicit``, else the nearest folder above the
    report holding campaign.yaml and fieldcal.db."""

    if explicit is not None:
        return Path(explicit)
    for folder in Path(report).resolve().parents:
        if (folder / MANIFEST).is_file() and (folder / STORE).is_file():
            return folder
    raise InputError("cannot tell which campaign this report belongs to",
                     context=str(report), hint="pass --campaign DIR (the signature is recorded "
                                               "in that campaign's audit trail)")


def check_approval(meaning: str, verdict, reason, where: str) -> None:
    """Approving a report whose verdict is FAIL needs a reason (it goes into the signature)."""
    if meaning == "approved" and str(verdict or "").lower() == "fail" and not (reason or "").strip():
        raise InputError("this report's verdict is FAIL: approving it needs a reason", context=where,
                         hint="add --reason TEXT (why it is approved although a tolerance failed)")


def sign_report(report, signer, meaning: str, campaign=None, supersedes=None, reason=None):
    """``fieldcal sign``: a detached signature over an existing report, recorded in the
    campaign's audit trail. Returns (sig_path, statement predicate)."""

    report = Path(report)
    if supersedes is not None and not (reason or "").strip():
        raise InputError("a signature naming a superseded report needs a reason",
                         hint="add --reason TEXT")
    sha = contents.file_sha256(report)
    content = contents.content_digest(report)
    fields = content.signature_fields
    shown = fields.get("Supersedes")
    if supersedes is None and shown not in (None, "none"):
        supersedes, reason = shown, reason or fields.get("Reason")
    elif supersedes is not None and shown not in (None, "none", supersedes):
        raise InputError(f"the report itself supersedes {shown}, not {supersedes}",
                         context=str(report))
    elif supersedes is not None and shown in (None, "none"):
        raise InputError(f"the report supersedes nothing, so a signature cannot say it supersedes {supersedes}",
                         context=str(report), hint="write the amended report with fieldcal report --supersedes ID")
    folder = find_campaign(report, campaign)

    with store.Store.open(folder / STORE) as st:
        st.require_intact()  # never sign on the strength of an altered store
        head = fields.get("Audit-chain head") or ""
        written = {e.detail.get("sha256"): e.detail for e in st.audit_entries() if e.action == "report_written"}
        if sha not in written:
            raise SignatureError("this file is not a report this campaign wrote: its SHA-256 is in no "
                                 "report_written entry of the audit trail (was it edited?)", context=str(report),
                                 hint=f"write the report again with fieldcal report {folder}")
        if not st.has_audit_hash(head):
            raise SignatureError("the report's audit-chain head is not in this campaign's store",
                                 context=str(folder), hint="pass the report's own campaign")
        check_approval(meaning, written[sha].get("verdict"), reason, str(report))
        signed_at = utc_now(whole_seconds=True)
        sp = add_signature(report, signer, meaning, content, sha, signed_at, False,
                           supersedes, reason, record=lambda env: st.audit(
                               signer.id, "report_signed", audit_detail(
                                   fields.get("Report id"), report, sha, signer, meaning,
                                   signed_at, supersedes, reason, False, env)))

        write_checkpoint(st, signer)
    return sp, {"report_id": fields.get("Report id"), "signed_at": signed_at,
                "supersedes": supersedes}


def is_recorded(entry_detail: dict, sha, keyid, pred, body_sha: str) -> bool:
    """Whether a report_signed audit entry records this very signature: by the digest of
    the signed statement (entries since it was recorded), else by subject, key, time and
    meaning (older entries), so another claim made later with the same key never matches."""
    d = entry_detail
    if d.get("statement_sha256"):
        return d["statement_sha256"] == body_sha
    return (d.get("sha256"), d.get("key_id"), d.get("signed_at"), d.get("meaning")) == \
        (sha, keyid, pred.get("signed_at"), pred.get("meaning"))


def drop_unrecorded(report, campaign=None, actor: str = "fieldcal", reason: str | None = None):
    """Remove from REPORT.sig.json every envelope the campaign's audit trail does not record
    (left by an interrupted signing of an older fieldcal, or made outside it); the removal
    is itself recorded ("signature_dropped", what was removed and why) before the file is
    rewritten. Returns the dropped envelopes' descriptions ([] when all are recorded)."""
    report = Path(report)
    sp = sig_path_for(report)
    if not sp.exists():
        raise InputError("this report has no signature file", context=str(sp))
    folder = find_campaign(report, campaign)
    sha = contents.file_sha256(report)
    with store.Store.open(folder / STORE) as st, sig_lock(report):
        st.require_intact()
        doc = read_sig_file(sp)
        signed = [e.detail for e in st.audit_entries() if e.action == "report_signed"
                  and e.detail.get("sha256") == sha]
        keep, dropped = [], []
        for n, env in enumerate(doc["envelopes"], start=1):
            try:
                stmt = json.loads(base64.b64decode(env["payload"], validate=True))
                pred, keyid = stmt["predicate"], str(env["signatures"][0]["keyid"])
                subj = stmt["subject"][0]["digest"]["sha256"]
            except (KeyError, IndexError, TypeError, ValueError, AttributeError, RecursionError):
                pred, keyid, subj = {}, "", None
            bsha = body_sha256(env) if isinstance(env, dict) else None
            if subj == sha and bsha and any(is_recorded(d, sha, keyid, pred, bsha) for d in signed):
                keep.append(env)
                continue
            dropped.append({"n": n, "statement_sha256": bsha, "key_id": keyid,
                            "meaning": pred.get("meaning") if isinstance(pred, dict) else None,
                            "signed_at": pred.get("signed_at") if isinstance(pred, dict) else None})
        if not dropped:
            return []
        st.audit(actor, "signature_dropped", {"file": report.name, "sha256": sha,
                                              "dropped": dropped, "kept": len(keep),
                                              "reason": reason or "not recorded in the audit trail"})
        doc["envelopes"] = keep
        _write_doc(report, doc)
    return dropped
