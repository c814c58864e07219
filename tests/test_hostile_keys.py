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
