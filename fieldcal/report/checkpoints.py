"""Signed checkpoints of the audit head, beside the store (docs/records.md).

A checkpoint is one line of ``fieldcal.db.checkpoints``::

    {"statement": {"format": "fieldcal-checkpoint/v1", "campaign": ..., "seq": N,
                   "head": "<hash of audit entry N>", "at": "<UTC>", "key_id": ...,
                   "signer": ..., "name": ...},
     "public_key": "<base64 raw Ed25519>", "sig": "<base64 Ed25519 over PREFIX + statement>"}

The statement is canonical JSON; the signature covers ``PREFIX`` followed by it, so it can
never be mistaken for a report signature. A head the store no longer holds is found by
``Store.verify`` (anchors.py); here each line's signature is checked, against the keyring
when one is given (a rewritten chain with re-made checkpoints needs someone else's key).
"""

from __future__ import annotations

import base64
import binascii
import json
import os

from fieldcal.report.keys import key_id_of
from fieldcal.store import anchors
from fieldcal.store.audit import canonical_json, utc_now

CHECKPOINT_FORMAT = "fieldcal-checkpoint/v1"
PREFIX = b"fieldcal-checkpoint/v1\n"


def write_checkpoint(store, signer) -> dict:
    """Append a checkpoint of ``store``'s current audit head, signed by ``signer``."""
    from cryptography.hazmat.primitives import serialization as ser


    entries = store.audit_entries()
    if not entries:
        return {}
    stmt = {"format": CHECKPOINT_FORMAT, "campaign": store.meta_get("campaign"),
            "seq": entries[-1].seq, "head": entries[-1].hash, "at": utc_now(whole_seconds=True),
            "key_id": signer.key_id, "signer": signer.id, "name": signer.name}
    pub = signer.private_key.public_key().public_bytes(ser.Encoding.Raw, ser.PublicFormat.Raw)
    sig = signer.private_key.sign(PREFIX + canonical_json(stmt).encode("utf-8"))
    rec = {"statement": stmt, "public_key": base64.b64encode(pub).decode(),
           "sig": base64.b64encode(sig).decode()}
    line = (json.dumps(rec, sort_keys=True, ensure_ascii=False) + "\n").encode("utf-8")
    path = anchors.checkpoints_path(store.path)
    with anchors.locked(store.path):
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)
    return stmt


def check_checkpoints(db, keyring=None) -> tuple[list[str], list[dict]]:
    """(problems, checkpoints) of the store at ``db``: each line's signature, and with a
    keyring that its key is trusted there. The heads themselves: Store.verify."""
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey


    recs, problems = anchors.read_checkpoints(db)
    seen = []
    for n, rec in recs:
        stmt = rec["statement"]
        label = f"checkpoints: line {n} (entry {stmt.get('seq')}, key {stmt.get('key_id')})"
        try:
            pub = base64.b64decode(str(rec.get("public_key")), validate=True)
            sig = base64.b64decode(str(rec.get("sig")), validate=True)
            if len(pub) != 32 or key_id_of(pub) != stmt.get("key_id"):
                raise ValueError("its public key does not match its key id")
            Ed25519PublicKey.from_public_bytes(pub).verify(
                sig, PREFIX + canonical_json(stmt).encode("utf-8"))
        except (binascii.Error, ValueError, TypeError, InvalidSignature) as exc:
            problems.append(f"{label}: signature invalid ({exc or 'altered'})")
            continue
        if keyring is not None and stmt.get("key_id") not in keyring.keys:
            problems.append(f"{label}: signed by a key that is not in the keyring "
                            f"{keyring.path}")
        seen.append({"line": n, "seq": stmt.get("seq"), "head": stmt.get("head"),
                     "at": stmt.get("at"), "key_id": stmt.get("key_id"),
                     "signer": stmt.get("signer")})
    return problems, seen
