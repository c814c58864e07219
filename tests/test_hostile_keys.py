"""Key files and keyrings with hostile values: every field validated, the scrypt parameters
bounded before the backend sees them, never a traceback (docs/records.md)."""

from __future__ import annotations

import json
import os

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldcal.errors import FieldcalError, SignatureError
from fieldcal.report import keys
from fieldcal.report.keyring import load_keyring

VALUES = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
                   st.text(max_size=30), st.lists(st.integers(), max_size=3),
                   st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
                   st.sampled_from(["", "AAAA", "2099-01-01T00:00:00Z", "9999-12-31T23:59:59-05:00",
                                    "prepared", "-----BEGIN X-----", "=" * 10, "\x00"]))


@pytest.fixture(scope="module")
def key(tmp_path_factory):
    kd = tmp_path_factory.mktemp("k")
    keys.new_key("k", "Kay", "pw", ("prepared",), kd)
    return kd, json.loads((kd / "k.key.json").read_text())


def put(kd, doc):
    p = kd / "k.key.json"
    p.write_text(json.dumps(doc))
    os.chmod(p, 0o600)


@pytest.mark.parametrize("changes, expect", [
    ({"n": 2**40}, "'n'"), ({"n": 3000}, "'n'"), ({"p": 3000}, "'p'"), ({"r": 0}, "'r'"),
    ({"n": 2**20, "r": 16}, "128\\*n\\*r"), ({"salt": "!!"}, "'salt'"), ({"nonce": "AAAA"}, "'nonce'"),
    ({"n": True}, "'n'"), ({"kdf": "argon2"}, "'kdf'"),
])
def test_kdf_parameters_are_bounded(tmp_path, key, changes, expect):
    kd = tmp_path / "kd"
    kd.mkdir()
    doc = json.loads(json.dumps(key[1]))
    doc["private_key"].update(changes)
    put(kd, doc)
    with pytest.raises(SignatureError, match=expect) as err:
        keys.load_signer("k", "pw", kd)
    assert err.value.exit_code == 2 and err.value.context.endswith("k.key.json")


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(["id", "name", "key_id", "public_key", "meanings", "created_at",
                              "private_key", "private_key.n", "private_key.r", "private_key.p",
                              "private_key.salt", "private_key.nonce", "private_key.ciphertext",
                              "private_key.kdf"]),
       value=VALUES)
def test_key_file_fields_never_crash(tmp_path, key, field, value):
    kd = tmp_path / "kd"
    kd.mkdir(exist_ok=True)
    doc = json.loads(json.dumps(key[1]))
    if "." in field:
        doc["private_key"][field.split(".")[1]] = value
    else:
        doc[field] = value
    put(kd, doc)
    try:
        keys.load_signer("k", "pw", kd)
    except FieldcalError as exc:
        assert exc.exit_code == 2
    try:
        keys.list_keys(kd)
    except FieldcalError as exc:
        assert exc.exit_code == 2


@pytest.fixture(scope="module")
def ring_doc(key):
    info = keys.list_keys(key[0])[0]
    return yaml.safe_load(keys.export_keyring([info]))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(["id", "name", "key_id", "public_key", "meanings", "valid_from",
                              "valid_until", "revoked_at", "revoked_reason"]), value=VALUES)
def test_keyring_fields_never_crash(tmp_path, ring_doc, field, value):
    doc = json.loads(json.dumps(ring_doc))
    doc["keys"][0][field] = value
    p = tmp_path / "ring.yaml"
    p.write_text(yaml.safe_dump(doc))
    try:
        load_keyring(p)
    except FieldcalError as exc:
        assert exc.exit_code == 2 and str(p) in str(exc)


def _tlv(tag: int, body: bytes) -> bytes:
    n, k = len(body), (len(body).bit_length() + 7) // 8
    head = bytes([n]) if n < 0x80 else bytes([0x80 | k]) + n.to_bytes(k, "big")
    return bytes([tag]) + head + body


def _legacy_doc(key, iterations=None):
    """A key file as fieldcal wrote it before scrypt sealing (PKCS#8 PBES2 PEM); with
    ``iterations`` the PBKDF2 count rewritten (the ciphertext left as is)."""
    import base64

    from cryptography.hazmat.primitives import serialization as ser
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    k = Ed25519PrivateKey.generate()
    pem = k.private_bytes(ser.Encoding.PEM, ser.PrivateFormat.PKCS8,
                          ser.BestAvailableEncryption(b"pw")).decode()
    if iterations is not None:  # EncryptedPrivateKeyInfo rebuilt with another iterationCount
        oid = lambda hexs: _tlv(0x06, bytes.fromhex(hexs))  # noqa: E731
        pbkdf2 = _tlv(0x30, _tlv(0x04, b"s" * 16) + _tlv(0x02, iterations.to_bytes(4, "big"))
                      + _tlv(0x30, oid("2a864886f70d0209") + b"\x05\x00"))
        kdf = _tlv(0x30, oid("2a864886f70d01050c") + pbkdf2)
        enc = _tlv(0x30, oid("60864801650304012a") + _tlv(0x04, b"i" * 16))
        der = _tlv(0x30, _tlv(0x30, oid("2a864886f70d01050d") + _tlv(0x30, kdf + enc)) + _tlv(0x04, b"c" * 64))
        b64 = base64.b64encode(der).decode()
        pem = "-----BEGIN ENCRYPTED PRIVATE KEY-----\n" + "\n".join(
            b64[i:i + 64] for i in range(0, len(b64), 64)) + "\n-----END ENCRYPTED PRIVATE KEY-----\n"
    pub = k.public_key().public_bytes(ser.Encoding.Raw, ser.PublicFormat.Raw)
    doc = json.loads(json.dumps(key[1]))
    doc.update(public_key=base64.b64encode(pub).decode(), key_id=keys.key_id_of(pub), private_key=pem)
    return doc


def test_legacy_pkcs8_key_still_signs(tmp_path, key):
    kd = tmp_path / "kd"
    kd.mkdir()
    doc = _legacy_doc(key)
    assert keys.pkcs8_pbkdf2_rounds(doc["private_key"]) == 2048  # what cryptography wrote
    put(kd, doc)
    assert keys.load_signer("k", "pw", kd).key_id == doc["key_id"]


@pytest.mark.parametrize("iterations", [2**31 - 1, 10_000_000, 1])
def test_legacy_pkcs8_iteration_count_is_bounded(tmp_path, key, iterations):
    kd = tmp_path / "kd"
    kd.mkdir()
    doc = _legacy_doc(key, iterations)
    assert keys.pkcs8_pbkdf2_rounds(doc["private_key"]) == iterations
    put(kd, doc)
    with pytest.raises(SignatureError, match=f"iterations, not {iterations}") as err:
        keys.load_signer("k", "pw", kd)
    assert err.value.exit_code == 2 and err.value.context.endswith("k.key.json")


def test_legacy_pem_other_than_pbes2_is_refused(tmp_path, key):
    from cryptography.hazmat.primitives import serialization as ser
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    kd = tmp_path / "kd"
    kd.mkdir()
    doc = _legacy_doc(key)
    doc["private_key"] = Ed25519PrivateKey.generate().private_bytes(
        ser.Encoding.PEM, ser.PrivateFormat.PKCS8, ser.NoEncryption()).decode()  # not sealed at all
    put(kd, doc)
    with pytest.raises(SignatureError, match="PBES2") as err:
        keys.load_signer("k", "pw", kd)
    assert err.value.exit_code == 2
