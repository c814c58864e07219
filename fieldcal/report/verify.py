"""Verifying a signed report: every problem found, each with its own exact message.

Checked per signature: the envelope's form, the Ed25519 signature over the DSSE PAE, the key
in the keyring (unknown, revoked, outside valid-from/until at signing time), the meaning
allowed for that key, the printed name against the keyring. Checked for the file: its
SHA-256 against the signed subject (bytes altered), its cell-by-cell content digest (bytes
altered but content unchanged, or content altered on which sheets, or the signature moved
from another report), and with a campaign store, that the signed audit head is in it.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

# the store package, not its Store: loaded on first use (PEP 562), only with --campaign
from fieldcal import store
from fieldcal.campaign.folder import STORE
from fieldcal.errors import InputError, SignatureError
from fieldcal.report import contents
from fieldcal.report.keys import parse_time
from fieldcal.report.signing import (
    PAYLOAD_TYPE,
    PREDICATE_TYPE,
    STATEMENT_TYPE,
    is_recorded,
    pae,
    read_sig_file,
    sig_path_for,
)


@dataclass
class SigResult:
    key_id: str
    name: str
    meaning: str
    signed_at: str
    valid: bool = True


CLOCK_SKEW_S = 300  # a signature dated more than 5 minutes ahead of this clock is refused
OFFLINE_NOTE = ("signing times are each signer's own claim: without --campaign a backdated "
                "signature (e.g. by a key revoked since) cannot be proven wrong offline; pass "
                "--campaign DIR to check every signature against the campaign's audit trail")


@dataclass
class Verification:
    report: str
    report_sha256: str
    signatures: list[SigResult] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def valid(self) -> bool:
        return not self.problems and bool(self.signatures) and all(s.valid for s in self.signatures)

    def to_json(self) -> dict:
        return {"valid": self.valid, "report_sha256": self.report_sha256,
                "signatures": [s.__dict__.copy() for s in self.signatures],
                "problems": list(self.problems), "warnings": list(self.warnings),
                "notes": list(self.notes)}


def _decode(env, n: int, problems: list[str]):
    """(statement, body, keyid, sig bytes) of envelope ``n``, or None with a problem."""
    try:
        if env.get("payloadType") != PAYLOAD_TYPE:
            raise ValueError(f"payloadType is not {PAYLOAD_TYPE}")
        body = base64.b64decode(env["payload"], validate=True)
        sigs = env["signatures"]
        if not isinstance(sigs, list) or len(sigs) != 1:
            raise ValueError("expected exactly one signature per envelope")
        keyid, sig = str(sigs[0]["keyid"]), base64.b64decode(sigs[0]["sig"], validate=True)
        stmt = json.loads(body)
        if stmt.get("_type") != STATEMENT_TYPE or stmt.get("predicateType") != PREDICATE_TYPE:
            raise ValueError("the payload is not a fieldcal in-toto Statement v1")
        pred = stmt["predicate"]
        for k, typ in (("signer", dict), ("meaning", str), ("signed_at", str),
                       ("content_digest", dict), ("campaign", dict)):
            if not isinstance(pred.get(k), typ):
                raise ValueError(f"the statement has no {k!r} ({typ.__name__})")
        if not isinstance(stmt["subject"][0]["digest"]["sha256"], str):
            raise ValueError("the statement's subject has no sha256")
    except (AttributeError, KeyError, IndexError, TypeError, ValueError, binascii.Error, RecursionError) as exc:
        problems.append(f"signature {n}: malformed envelope ({exc})")
        return None
    return stmt, body, keyid, sig


def _check_key(n, pred, keyid, body, sig, keyring, res: SigResult, problems) -> None:
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey


    label = f"signature {n} ({res.meaning} by {res.name}, key {keyid})"

    def bad(msg: str) -> None:
        res.valid = False
        problems.append(f"{label}: {msg}")

    if keyring is None:
        return bad("unknown key: no keyring given (pass --keyring FILE)")
    entry = keyring.keys.get(keyid)
    if entry is None:
        return bad(f"unknown key: {keyid} is not in the keyring {keyring.path}")
    try:
        Ed25519PublicKey.from_public_bytes(entry.info.public_key).verify(sig, pae(PAYLOAD_TYPE, body))
    except InvalidSignature:
        bad("signature invalid: the signed statement was altered after signing, or this key "
            "did not sign it")
    if pred["signer"].get("key_id") != keyid:
        bad(f"signature invalid: the statement names key {pred['signer'].get('key_id')}")
    if pred["signer"].get("name") != entry.info.name:
        bad(f"printed name {pred['signer'].get('name')!r} differs from the keyring's "
            f"{entry.info.name!r}")
    try:
        at = parse_time(pred["signed_at"], "signed_at")
    except SignatureError:
        return bad(f"signed_at {pred['signed_at']!r} is not a UTC time")
    now = datetime.now(UTC)
    if (at - now).total_seconds() > CLOCK_SKEW_S:
        bad(f"dated in the future: signed_at {pred['signed_at']} is more than "
            f"{CLOCK_SKEW_S // 60} minutes after this computer's clock ({now:%Y-%m-%dT%H:%M:%SZ})")
    if entry.revoked_at is not None and at >= entry.revoked_at:
        why = f" ({entry.info.revoked_reason})" if entry.info.revoked_reason else ""
        bad(f"key revoked at {entry.info.revoked_at}{why}, before this signature "
            f"({pred['signed_at']})")
    if (entry.valid_from is not None and at < entry.valid_from) or \
            (entry.valid_until is not None and at > entry.valid_until):
        bad(f"key not valid at signing time {pred['signed_at']} (valid from "
            f"{entry.info.valid_from or 'always'} until {entry.info.valid_until or 'open'})")
    if res.meaning not in entry.info.meanings:
        bad(f"meaning {res.meaning!r} not allowed for this key (allowed: "
            f"{', '.join(entry.info.meanings)})")


def _check_file(stmt, n, sha, content_fn, res: SigResult, problems) -> None:
    pred = stmt["predicate"]
    if stmt["subject"][0]["digest"]["sha256"] == sha:
        return
    res.valid = False
    try:
        content = content_fn()
    except InputError as exc:
        problems.append(f"signature {n}: bytes altered: the file no longer reads as a "
                        f"workbook ({exc.message})")
        return
    signed = pred["content_digest"]
    mine, theirs = content.signature_fields.get("Report id"), pred.get("report_id")
    if signed.get("sha256") == content.sha256:
        problems.append(f"signature {n}: bytes altered, content unchanged: the file was "
                        "re-saved or re-zipped but every cell is as signed (the signature "
                        "covers the exact bytes)")
    elif theirs and mine != theirs:
        problems.append(f"signature {n}: signature belongs to another report: it signs report "
                        f"{theirs} ({stmt['subject'][0].get('name')}), this file is report "
                        f"{mine or 'without a report id'}")
    else:
        sheets = contents.changed_sheets(signed.get("sheets") or {}, content.sheets)
        problems.append(f"signature {n}: content altered: cells changed on sheet(s) "
                        f"{', '.join(sheets) or '?'} since signing")


def verify_report(report, keyring=None, campaign=None) -> Verification:
    """Check every signature of ``report`` (``keyring``: a Keyring or None; ``campaign``:
    a campaign folder whose store must hold the signed audit heads)."""
    report = Path(report)
    if not report.is_file():
        raise InputError("report not found", context=str(report))
    out = Verification(str(report), contents.file_sha256(report))
    sp = sig_path_for(report)
    try:
        doc = read_sig_file(sp)
    except FileNotFoundError:
        out.problems.append(f"no signature: {sp.name} not found beside the report")
        return out
    except SignatureError as exc:
        out.problems.append(str(exc))
        return out
    if not doc["envelopes"]:
        out.problems.append(f"no signature: {sp.name} holds no envelope")
    read: dict = {}  # "full": Content, "sheet": SignatureSheet, or the InputError reading it

    def once(key, fn):
        if key not in read:
            try:
                read[key] = fn(report)
            except InputError as exc:
                read[key] = exc
        if isinstance(read[key], InputError):
            raise read[key]
        return read[key]

    def content():
        return once("full", contents.content_digest)

    def sheet():
        # what the Signature sheet says: from the full digest once one was needed (bytes
        # altered), else from that sheet alone (bytes as signed: the digest is not needed)
        return content() if "full" in read else once("sheet", contents.signature_sheet)

    heads = []
    visible = []  # (n, res, predicate) of signatures that claim a row on the Signature sheet
    first: dict[bytes, int] = {}  # signed statement -> the envelope that first holds it
    for n, env in enumerate(doc["envelopes"], start=1):
        dec = _decode(env if isinstance(env, dict) else {}, n, out.problems)
        if dec is None:
            out.signatures.append(SigResult("", "", "", "", False))
            continue
        stmt, body, keyid, sig = dec
        if body in first:  # the same signed statement twice: listed once, reported
            out.problems.append(f"signature {n}: a duplicate of signature {first[body]} (the "
                                "same signed statement twice: the signature file was edited)")
            continue
        first[body] = n
        pred = stmt["predicate"]
        res = SigResult(keyid, str(pred["signer"].get("name")), str(pred["meaning"]),
                        str(pred["signed_at"]))
        out.signatures.append(res)
        _check_key(n, pred, keyid, body, sig, keyring, res, out.problems)
        _check_file(stmt, n, out.report_sha256, content, res, out.problems)
        _check_claims(n, pred, sheet, res, out.problems)
        heads.append((n, res, pred.get("campaign") or {}, stmt, keyid, body))
        if pred.get("visible_on_signature_sheet"):
            visible.append((n, res, pred, keyid))
    _check_sheet(sheet, visible, out.problems)
    out.warnings.extend(four_eyes([h[3]["predicate"] for h in heads]))
    if campaign is not None:
        _check_campaign(campaign, heads, out.report_sha256, out.problems, out.notes)
    else:
        out.notes.append(OFFLINE_NOTE)
    return out


def four_eyes(predicates: list[dict]) -> list[str]:
    """Warnings when one person both prepared a report and reviewed or approved it (the
    four-eyes principle: the approval is meant to be a second person's). One person: the same
    signer id, printed name or key id."""
    def person(p):
        s = p.get("signer") or {}
        return {("id", str(s.get("id") or "")), ("name", " ".join(str(s.get("name") or "").lower().split())),
                ("key", str(s.get("key_id") or ""))} - {("id", ""), ("name", ""), ("key", "")}
    prepared = [p for p in predicates if p.get("meaning") == "prepared"]
    out = []
    for p in predicates:
        if p.get("meaning") not in ("reviewed", "approved"):
            continue
        for q in prepared:
            if person(p) & person(q):
                who = (p.get("signer") or {}).get("name") or (p.get("signer") or {}).get("id")
                w = (f"four-eyes: {who} both prepared and {p['meaning']} this report (the "
                     f"{p['meaning']} signature is meant to be a second person's)")
                if w not in out:
                    out.append(w)
    return out


def four_eyes_of(sig_path) -> list[str]:
    """four_eyes() over the statements in a signature file (read, not verified: sign uses it)."""

    preds = []
    for env in read_sig_file(sig_path)["envelopes"]:
        try:
            preds.append(json.loads(base64.b64decode(env["payload"]))["predicate"])
        except (KeyError, TypeError, ValueError):
            continue
    return four_eyes(preds)


def _check_claims(n, pred, content_fn, res: SigResult, problems) -> None:
    """What the signed statement says must agree with the report it is attached to: its
    supersedes, and a signing time not before the report's own data (no backdating)."""

    try:
        fields = content_fn().signature_fields
    except InputError:
        return  # reported by _check_file
    shown = fields.get("Supersedes") or "none"
    signed = pred.get("supersedes") or "none"
    if shown != signed:
        res.valid = False
        problems.append(f"signature {n}: supersedes mismatch: the signature says {signed}, "
                        f"the report says {shown}")
    as_of = fields.get("Data as of (UTC)")
    if as_of:
        try:
            # signed_at has whole seconds; the data time has microseconds
            if parse_time(str(pred.get("signed_at")), "signed_at") < \
                    parse_time(as_of, "data as of").replace(microsecond=0):
                res.valid = False
                problems.append(f"signature {n}: backdated: signed_at {pred.get('signed_at')} is before "
                                f"the report's data ({as_of})")
        except SignatureError:
            pass  # an unreadable signed_at is reported by _check_key


def _check_sheet(content_fn, visible, problems) -> None:
    """Every signature the Signature sheet shows needs a valid signature behind it, and every
    signature made at report time must be on the sheet (docs/records.md, Signatures)."""
    try:
        rows = list(content_fn().signature_rows)
    except InputError:
        return
    claimed = {}
    for n, res, pred, keyid in visible:
        key = (str(pred.get("meaning")), str(pred["signer"].get("name")), str(pred["signer"].get("id")),
               str(keyid), str(pred.get("signed_at")))
        claimed[key] = (n, res)
    for row in rows:
        hit = claimed.pop(tuple(row), None)
        if hit is None or not hit[1].valid:
            problems.append(f"Signature sheet: it shows '{row[0]}' by {row[1]} (key {row[3]}, {row[4]}) "
                            "but no valid signature in the .sig.json file stands behind it")
    for (meaning, name, _sid, keyid, at), (n, res) in claimed.items():
        res.valid = False
        problems.append(f"signature {n}: made at report time ({meaning} by {name}, key {keyid}, {at}) "
                        "but not shown on the Signature sheet")


def _check_campaign(folder, heads, file_sha, problems, notes) -> None:
    """Against the campaign's store (checked intact first): every signature must be one the
    audit trail records, and every signature it records for these bytes must be there."""


    with store.Store.open(Path(folder) / STORE, readonly=True) as st, st.snapshot():
        st.require_intact()
        cid = st.meta_get("campaign")
        entries = st.audit_entries()
        hashes = {e.hash for e in entries}
        written = {e.detail.get("sha256") for e in entries if e.action == "report_written"}
        signed = [e for e in entries if e.action == "report_signed"]
        matched: set[int] = set()
        for n, res, camp, stmt, keyid, body in heads:
            sha = stmt["subject"][0]["digest"].get("sha256")
            body_sha = hashlib.sha256(body).hexdigest()
            hit = [e for e in signed if e.detail.get("sha256") == sha and
                   is_recorded(e.detail, sha, keyid, stmt["predicate"], body_sha)]
            matched.update(e.seq for e in hit)
            if sha not in written:
                res.valid = False
                problems.append(f"signature {n}: campaign mismatch: the signed file is not a report this "
                                f"campaign's store records as written (SHA-256 {str(sha)[:16]}...)")
            elif not hit:
                res.valid = False
                problems.append(f"signature {n}: campaign mismatch: this signature is not in the campaign's "
                                "audit trail (made outside fieldcal, its meaning or time was changed, or "
                                "left by a failed signing: fieldcal drop-unrecorded REPORT removes it)")
            if camp.get("id") != cid:
                res.valid = False
                problems.append(f"signature {n}: campaign mismatch: signed for campaign "
                                f"{camp.get('id')!r}, the store at {folder} is {cid!r}")
            elif str(camp.get("audit_head")) not in hashes:
                res.valid = False
                problems.append(f"signature {n}: campaign mismatch: audit head "
                                f"{camp.get('audit_head')} is not in the store at {folder}")
        present = [e for e in signed if e.seq in matched]
        for e in signed:
            if e.detail.get("sha256") == file_sha and e.seq not in matched:
                d = e.detail
                what = (f"the audit trail (entry {e.seq}) records '{d.get('meaning')}' by "
                        f"{d.get('name')} (key {d.get('key_id')}, {d.get('signed_at')})")
                again = [x for x in present if x.seq > e.seq and
                         (x.detail.get("key_id"), x.detail.get("meaning")) ==
                         (d.get("key_id"), d.get("meaning"))]
                if again:
                    notes.append(f"{what}; the signature file lacks it, and the same key signed "
                                 f"the same meaning again later (entry {again[0].seq})")
                else:
                    problems.append(f"missing signature: {what} but the signature file lacks "
                                    "it (removed, lost, or its signing was interrupted: sign "
                                    "again)")
