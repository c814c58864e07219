"""Signing and verification: every kind of tampering is detected with its own message."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import shutil
import stat
import zipfile

import pytest
import yaml

from fieldcal.errors import FieldcalError, InputError, SignatureError
from fieldcal.report import keys
from fieldcal.report.keyring import load_keyring
from fieldcal.report.signing import sig_path_for, sign_report
from fieldcal.report.verify import verify_report
from fieldcal.report.writer import write_report


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    from fieldcal.app.demo import run_demo

    root = tmp_path_factory.mktemp("sign")
    folder, _, _ = run_demo(root / "demo", 6)
    kd = root / "keys"
    op = keys.new_key("jqi", "Jane Q. Inspector", "pw-jqi", ("prepared",), kd)
    qa = keys.new_key("qa", "Lee QA", "pw-qa", ("reviewed", "approved"), kd)
    ring = root / "ring.yaml"
    ring.write_text(keys.export_keyring([op, qa]))
    signer = keys.load_signer("jqi", "pw-jqi", kd)
    res = write_report(folder, folder / "reports" / "signed.xlsx", signer=signer, meaning="prepared")
    return {"root": root, "folder": folder, "kd": kd, "ring": ring, "op": op, "qa": qa,
            "signer": signer, "report": res.path, "res": res}


@pytest.fixture
def copy(env, tmp_path):
    """A fresh copy of the signed report and its signature file."""
    dst = tmp_path / "r.xlsx"
    shutil.copyfile(env["report"], dst)
    shutil.copyfile(sig_path_for(env["report"]), sig_path_for(dst))
    return dst


def check(path, env, ring=None, campaign=None):
    v = verify_report(path, load_keyring(ring or env["ring"]), campaign)
    return v, " | ".join(v.problems)


def ring_with(env, tmp_path, **changes):
    doc = yaml.safe_load(env["ring"].read_text())
    doc["keys"][0].update(changes)
    p = tmp_path / "ring2.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def edit_envelope(path, fn):
    sp = sig_path_for(path)
    doc = json.loads(sp.read_text())
    env0 = doc["envelopes"][0]
    stmt = json.loads(base64.b64decode(env0["payload"]))
    fn(stmt["predicate"])
    env0["payload"] = base64.b64encode(json.dumps(stmt).encode()).decode()
    sp.write_text(json.dumps(doc))


def test_valid_report_verifies_and_shows_the_signature(env, copy):
    from fieldcal.report.contents import read_cells

    v, probs = check(copy, env, campaign=env["folder"])
    assert v.valid, probs
    assert v.report_sha256 == hashlib.sha256(copy.read_bytes()).hexdigest()
    j = v.to_json()
    assert j["signatures"][0] == {"key_id": env["op"].key_id, "name": "Jane Q. Inspector",
                                  "meaning": "prepared", "signed_at": j["signatures"][0]["signed_at"],
                                  "valid": True}
    sig = read_cells(copy)["Signature"]
    row = next(r for r in sig if r and r[0] == "prepared")
    assert row[1:5] == ["Jane Q. Inspector", "jqi", env["op"].key_id, j["signatures"][0]["signed_at"]]


def test_envelope_is_dsse_over_an_in_toto_statement(env):
    doc = json.loads(sig_path_for(env["report"]).read_text())
    e = doc["envelopes"][0]
    assert e["payloadType"] == "application/vnd.in-toto+json"
    assert e["signatures"][0]["keyid"] == env["op"].key_id
    stmt = json.loads(base64.b64decode(e["payload"]))
    assert stmt["_type"] == "https://in-toto.io/Statement/v1"
    assert stmt["subject"][0]["digest"]["sha256"] == env["res"].sha256
    p = stmt["predicate"]
    assert p["meaning"] == "prepared" and p["signer"]["name"] == "Jane Q. Inspector"
    assert p["content_digest"]["sha256"] == env["res"].content_sha256
    assert p["campaign"]["id"] == "DEMO-SEED-HALL" and len(p["campaign"]["audit_head"]) == 64
    assert p["tool"]["name"] == "fieldcal" and p["supersedes"] is None


def test_flipped_byte(env, copy):
    data = bytearray(copy.read_bytes())
    data[len(data) // 2] ^= 0x01
    copy.write_bytes(bytes(data))
    v, probs = check(copy, env)
    assert not v.valid and "bytes altered" in probs


def test_rezipped_unchanged_is_bytes_altered_content_unchanged(env, copy):
    src = zipfile.ZipFile(copy)
    items = [(i, src.read(i.filename)) for i in src.infolist()]
    src.close()
    with zipfile.ZipFile(copy, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for info, data in items:
            info.date_time = (2001, 2, 3, 4, 5, 6)
            zf.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED)
    v, probs = check(copy, env)
    assert not v.valid and "bytes altered, content unchanged" in probs


def test_edited_cell_resaved(env, copy):
    from openpyxl import load_workbook

    wb = load_workbook(copy)
    ws = wb["External field"]
    cell = next(c for row in ws.iter_rows() for c in row if isinstance(c.value, float))
    cell.value += 0.01
    wb.save(copy)
    v, probs = check(copy, env)
    assert not v.valid and "content altered: cells changed on sheet(s) External field" in probs


def test_signature_moved_to_another_report(env, copy, tmp_path):
    first = write_report(env["folder"], tmp_path / "first.xlsx")
    other = write_report(env["folder"], tmp_path / "other.xlsx", supersedes=first.report_id,
                         reason="test")
    shutil.copyfile(sig_path_for(copy), sig_path_for(other.path))
    v, probs = check(other.path, env)
    assert not v.valid and "signature belongs to another report" in probs


def test_edited_meaning(env, copy):
    edit_envelope(copy, lambda p: p.update(meaning="approved"))
    v, probs = check(copy, env)
    assert not v.valid and "signature invalid" in probs
    assert v.signatures[0].meaning == "approved"


def test_edited_name(env, copy):
    edit_envelope(copy, lambda p: p["signer"].update(name="Someone Else"))
    v, probs = check(copy, env)
    assert "signature invalid" in probs and "printed name 'Someone Else' differs" in probs


def test_revoked_key(env, copy, tmp_path):
    ring = ring_with(env, tmp_path, revoked_at="2000-01-01T00:00:00Z",
                     revoked_reason="laptop stolen")
    v, probs = check(copy, env, ring)
    assert not v.valid and "key revoked at 2000-01-01T00:00:00Z (laptop stolen)" in probs


def test_revoked_after_signing_still_verifies(env, copy, tmp_path):
    v, probs = check(copy, env, ring_with(env, tmp_path, revoked_at="2999-01-01T00:00:00Z"))
    assert v.valid, probs


def test_expired_key(env, copy, tmp_path):
    ring = ring_with(env, tmp_path, valid_from="2000-01-01T00:00:00Z",
                     valid_until="2001-01-01T00:00:00Z")
    v, probs = check(copy, env, ring)
    assert not v.valid and "key not valid at signing time" in probs


def test_meaning_not_allowed(env, copy, tmp_path):
    v, probs = check(copy, env, ring_with(env, tmp_path, meanings=["approved"]))
    assert not v.valid and "meaning 'prepared' not allowed for this key" in probs


def test_unknown_key(env, copy, tmp_path):
    doc = yaml.safe_load(env["ring"].read_text())
    doc["keys"] = doc["keys"][1:]
    p = tmp_path / "qa-only.yaml"
    p.write_text(yaml.safe_dump(doc))
    v, probs = check(copy, env, p)
    assert not v.valid and "unknown key" in probs
    assert "unknown key: no keyring given" in " ".join(verify_report(copy).problems)


def test_missing_signature(env, copy):
    sig_path_for(copy).unlink()
    v, probs = check(copy, env)
    assert not v.valid and probs.startswith("no signature")


def test_campaign_mismatch(env, copy, tmp_path):
    from fieldcal.app.demo import run_demo

    other, _, _ = run_demo(tmp_path / "other", seed=99)
    v, probs = check(copy, env, campaign=other)
    assert not v.valid and "campaign mismatch: audit head" in probs


def test_signatures_accumulate_and_are_audited(env, copy, tmp_path):
    from fieldcal.store import Store

    qa = keys.load_signer("qa", "pw-qa", env["kd"])
    with pytest.raises(SignatureError, match="may not sign as 'prepared'"):
        sign_report(copy, qa, "prepared", env["folder"])
    sp, info = sign_report(copy, qa, "approved", env["folder"])
    v, probs = check(copy, env, campaign=env["folder"])
    assert v.valid, probs
    assert [s.meaning for s in v.signatures] == ["prepared", "approved"]
    with Store.open(env["folder"] / "fieldcal.db") as st:
        e = st.audit_entries()[-1]
        assert st.verify() == []
    assert e.action == "report_signed" and e.actor == "qa" and e.detail["meaning"] == "approved"
    assert e.detail["report_id"] == info["report_id"]


def test_sign_refuses_another_campaign(env, copy, tmp_path):
    from fieldcal.app.demo import run_demo

    other, _, _ = run_demo(tmp_path / "o", seed=7)
    with pytest.raises(SignatureError, match="not a report this campaign wrote"):
        sign_report(copy, env["signer"], "prepared", other)


def test_keys(env, tmp_path):
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    op = env["op"]
    assert op.key_id == hashlib.sha256(op.public_key).hexdigest()[:16]
    Ed25519PublicKey.from_public_bytes(op.public_key)
    assert stat.S_IMODE(os.stat(op.path).st_mode) == 0o600
    sealed = json.loads(open(op.path).read())["private_key"]
    assert sealed["kdf"] == "scrypt" and sealed["n"] >= 2**15 and sealed["cipher"] == "chacha20-poly1305"
    raw = base64.b64decode(sealed["ciphertext"])
    assert len(raw) == 32 + 16  # the 32-byte key and the Poly1305 tag, nothing in clear
    with pytest.raises(SignatureError, match="wrong passphrase"):
        keys.load_signer("jqi", "nope", env["kd"])
    with pytest.raises(InputError, match="exists already") as exc:
        keys.new_key("jqi", "Jane", "x", key_dir=env["kd"])
    assert "never reused" in exc.value.hint
    assert keys.find_key(op.key_id, env["kd"])[0].id == "jqi"


def test_keyring_errors_name_the_line(env, tmp_path):
    doc = yaml.safe_load(env["ring"].read_text())
    doc["keys"][1]["key_id"] = "0" * 16
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    with pytest.raises(SignatureError, match="does not match its public_key") as exc:
        load_keyring(p)
    assert exc.value.context.startswith(f"{p}:")
    p.write_text("keyring: 1\nkeys:\n- id: a\n  name: A\n  key_id: x\n  public_key: x\n"
                 "  meanings: [prepared]\n  valid_until: tomorrow\n")
    with pytest.raises(SignatureError):
        load_keyring(p)


def test_verifier_never_crashes_on_garbage(env, copy):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    sp = sig_path_for(copy)
    good = sp.read_text()
    ring = load_keyring(env["ring"])

    @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.integers(0, len(good) - 1), st.text(max_size=3))
    def fuzz(pos, junk):
        sp.write_text(good[:pos] + junk + good[pos + 1:])
        try:
            v = verify_report(copy, ring)
        except FieldcalError:
            return
        if v.valid:  # then what was signed is unchanged (only whitespace or unsigned keys)
            e, g = json.loads(sp.read_text())["envelopes"], json.loads(good)["envelopes"]
            dec = [(base64.b64decode(x["payload"]), base64.b64decode(x["signatures"][0]["sig"]))
                   for x in e]
            assert dec == [(base64.b64decode(x["payload"]),
                            base64.b64decode(x["signatures"][0]["sig"])) for x in g]

    fuzz()



def test_forged_row_on_the_signature_sheet_is_detected(env, copy, tmp_path):
    """A signature row added to the visible sheet has no valid envelope behind it."""
    from openpyxl import load_workbook

    wb = load_workbook(copy)
    ws = wb["Signature"]
    header = next(r for r in range(1, ws.max_row + 1) if ws.cell(r, 1).value == "Meaning")
    ws.insert_rows(header + 2)
    for c, v in enumerate(["approved", "Lee QA", "qa-lee", "d976000000000000", "2030-01-01T00:00:00Z"], 1):
        ws.cell(header + 2, c, v)
    forged = tmp_path / "forged.xlsx"
    wb.save(forged)
    shutil.copyfile(sig_path_for(copy), sig_path_for(forged))
    v, probs = check(forged, env)
    assert not v.valid and "no valid signature in the .sig.json file stands behind it" in probs


def test_sign_refuses_an_edited_workbook_and_a_false_supersedes(env, copy, tmp_path):
    from openpyxl import load_workbook

    wb = load_workbook(copy)
    wb["Summary"]["B2"] = "edited"
    edited = tmp_path / "edited.xlsx"
    wb.save(edited)
    with pytest.raises(SignatureError, match="not a report this campaign wrote"):
        sign_report(edited, env["signer"], "prepared", env["folder"])
    with pytest.raises(InputError, match="supersedes nothing"):
        sign_report(copy, env["signer"], "prepared", env["folder"], supersedes="FC-0000000000000000",
                    reason="x")


def test_backdated_signature_is_detected(env, copy):
    edit_envelope(copy, lambda p: p.update(signed_at="2001-01-01T00:00:00Z"))
    v, probs = check(copy, env)
    assert not v.valid and "backdated" in probs


def test_signed_report_is_not_replaced_and_supersedes_must_exist(env, copy):
    from fieldcal.report.writer import write_report as wr

    with pytest.raises(InputError, match="this report is signed"):
        wr(env["folder"], copy)
    with pytest.raises(InputError, match="no report with that id"):
        wr(env["folder"], copy.with_name("x.xlsx"), supersedes="FC-NOPE", reason="r")



def test_sealed_key_cannot_be_moved_to_another_key_file(env, tmp_path):
    """The key id is the associated data: a sealed private key pasted into another key file fails."""
    kd = tmp_path / "k"
    a = keys.new_key("a", "A A", "pw-a", key_dir=kd)
    b = keys.new_key("b", "B B", "pw-b", key_dir=kd)
    doc_a, doc_b = json.loads(open(a.path).read()), json.loads(open(b.path).read())
    doc_b["private_key"] = doc_a["private_key"]
    open(b.path, "w").write(json.dumps(doc_b))
    with pytest.raises(SignatureError, match="wrong passphrase"):
        keys.load_signer("b", "pw-a", kd)
    assert keys.load_signer("a", "pw-a", kd).key_id == a.key_id
