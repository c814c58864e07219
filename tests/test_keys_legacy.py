"""A key file written before scrypt sealing (the private key as an encrypted PKCS#8 PEM) still
loads, signs and refuses a wrong passphrase (docs/records.md, Signatures)."""

from __future__ import annotations

import base64
import json
import os

import pytest
from cryptography.hazmat.primitives import serialization as ser
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from fieldcal.errors import SignatureError
from fieldcal.report import keys


def write_pkcs8_key_file(folder, key_id_name: str, name: str, passphrase: str) -> tuple[bytes, str]:
    """A key file exactly as fieldcal wrote them before the scrypt seal: the fields of
    ``fieldcal-key/v1`` with ``private_key`` an encrypted PKCS#8 PEM (PBES2). Returns
    (raw public key, path)."""
    priv = Ed25519PrivateKey.generate()
    pub = priv.public_key().public_bytes(ser.Encoding.Raw, ser.PublicFormat.Raw)
    pem = priv.private_bytes(ser.Encoding.PEM, ser.PrivateFormat.PKCS8,
                             ser.BestAvailableEncryption(passphrase.encode("utf-8")))
    doc = {"format": keys.KEY_FORMAT, "id": key_id_name, "name": name, "key_id": keys.key_id_of(pub),
           "public_key": base64.b64encode(pub).decode(), "meanings": ["prepared", "reviewed"],
           "created_at": "2026-01-05T09:30:00Z", "private_key": pem.decode("ascii")}
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{key_id_name}.key.json"
    path.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    os.chmod(path, 0o600)
    return pub, str(path)


def test_an_older_pkcs8_key_loads_and_signs(tmp_path):
    kd = tmp_path / "keys"
    pub, path = write_pkcs8_key_file(kd, "old-jqi", "Jane Q. Inspector", "pw-old")
    assert "BEGIN ENCRYPTED PRIVATE KEY" in open(path).read()
    (info,) = keys.list_keys(kd)
    assert (info.id, info.key_id, info.public_key) == ("old-jqi", keys.key_id_of(pub), pub)
    signer = keys.load_signer("old-jqi", "pw-old", kd)
    assert (signer.key_id, signer.name, signer.meanings) == (info.key_id, "Jane Q. Inspector", ("prepared", "reviewed"))
    message = b"the DSSE pre-authentication encoding of a report"
    Ed25519PublicKey.from_public_bytes(pub).verify(signer.private_key.sign(message), message)  # raises if wrong
    assert keys.load_signer(info.key_id, "pw-old", kd).key_id == info.key_id  # found by key id too


def test_an_older_pkcs8_key_refuses_a_wrong_passphrase(tmp_path):
    kd = tmp_path / "keys"
    write_pkcs8_key_file(kd, "old-lee", "Lee QA", "right")
    with pytest.raises(SignatureError, match="wrong passphrase for key old-lee"):
        keys.load_signer("old-lee", "wrong", kd)


def test_an_older_pkcs8_key_with_another_public_key_is_refused(tmp_path):
    """The PEM decrypts, but it is not the private half of the file's public key."""
    kd = tmp_path / "keys"
    _, path = write_pkcs8_key_file(kd, "old-a", "A A", "pw")
    doc = json.loads(open(path).read())
    other = Ed25519PrivateKey.generate().private_bytes(ser.Encoding.PEM, ser.PrivateFormat.PKCS8,
                                                       ser.BestAvailableEncryption(b"pw"))
    doc["private_key"] = other.decode("ascii")
    open(path, "w").write(json.dumps(doc))
    with pytest.raises(SignatureError, match="private and public keys do not match"):
        keys.load_signer("old-a", "pw", kd)
