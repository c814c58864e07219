"""Signatures that cannot be lost or faked past the campaign: two signers at once, the audit
entry before the file, dropping unrecorded envelopes, future dates, duplicated, removed and
backdated approvals, private key modes, and refusing an altered store (docs/records.md)."""

from __future__ import annotations

import base64
import json
import multiprocessing as mp
import os
import shutil
import sqlite3

import pytest

from fieldcal.errors import IntegrityError, SignatureError
from fieldcal.report import keys
from fieldcal.report.keyring import load_keyring
from fieldcal.report.signing import add_signature, drop_unrecorded, sig_path_for, sign_report
from fieldcal.report.verify import verify_report
from fieldcal.report.writer import write_report
from fieldcal.store import Store


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    from fieldcal.app.demo import run_demo

    root = tmp_path_factory.mktemp("trust")
    folder, _, _ = run_demo(root / "demo")
    kd = root / "keys"
    op = keys.new_key("op", "Olga Operator", "pw-op", ("prepared",), kd)
    qa = keys.new_key("qa", "Quinn QA", "pw-qa", ("reviewed", "approved"), kd)
    ring = root / "ring.yaml"
    ring.write_text(keys.export_keyring([op, qa]))
    signer = keys.load_signer("op", "pw-op", kd)
    write_report(folder, folder / "reports" / "r.xlsx", signer=signer, meaning="prepared")
    return {"root": root, "folder": folder, "kd": kd, "ring": ring, "op": signer,
            "qa": keys.load_signer("qa", "pw-qa", kd)}


@pytest.fixture
def camp(base, tmp_path):
    """A private copy of the signed campaign: (folder, report)."""
    folder = tmp_path / "camp"
    shutil.copytree(base["folder"], folder)
    return folder, folder / "reports" / "r.xlsx"


def check(report, base, campaign=None, ring=None):
    v = verify_report(report, load_keyring(ring or base["ring"]), campaign)
    return v, " | ".join(v.problems)


def envelopes(report):
    return json.loads(sig_path_for(report).read_text())["envelopes"]


def write_envelopes(report, envs):
    doc = json.loads(sig_path_for(report).read_text())
    doc["envelopes"] = envs
    sig_path_for(report).write_text(json.dumps(doc))


def _sign_after_barrier(report, kd, barrier, key, pw, meaning, q):
    try:
        signer = keys.load_signer(key, pw, kd)
        barrier.wait(timeout=120)
        sign_report(report, signer, meaning)
        q.put("ok")
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        q.put(f"{type(exc).__name__}: {exc}")


@pytest.mark.skipif(os.name != "posix", reason="fork and flock")
def test_two_signers_at_once_keep_both_signatures(base, camp, tmp_path):
    """Two processes released together by a barrier sign the same report, three times
    over with new keys: every signature is in the file and in the audit trail."""
    folder, report = camp
    kd = tmp_path / "keys"
    infos = [keys.new_key(f"qa{i}", f"QA Person {i}", "pw", ("reviewed", "approved"), kd)
             for i in range(3)]
    ring = tmp_path / "ring.yaml"
    ring.write_text(keys.export_keyring(
        [keys.find_key("op", base["kd"])[0], *infos]))
    ctx = mp.get_context("fork")
    for trial in range(3):
        barrier, q = ctx.Barrier(2), ctx.Queue()
        procs = [ctx.Process(target=_sign_after_barrier,
                             args=(report, kd, barrier, f"qa{trial}", "pw", m, q))
                 for m in ("reviewed", "approved")]
        for p in procs:
            p.start()
        results = [q.get(timeout=300) for _ in procs]
        for p in procs:
            p.join(timeout=60)
        assert results == ["ok", "ok"], results
        v, probs = check(report, base, campaign=folder, ring=ring)
        assert v.valid, probs
        assert len(v.signatures) == 1 + 2 * (trial + 1)
    with Store.open(folder / "fieldcal.db") as st:
        assert [e.action for e in st.audit_entries()].count("report_signed") == 7


def test_failed_file_write_leaves_no_unrecorded_signature(base, camp, monkeypatch):
    """The audit entry is committed before the file: a failure in between leaves a
    signature the campaign knows the file lacks, never one it does not know."""
    from fieldcal.report import signing

    folder, report = camp

    def full_disk(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(signing, "_write_doc", full_disk)
    with pytest.raises(OSError):
        sign_report(report, base["qa"], "approved")
    monkeypatch.undo()
    assert len(envelopes(report)) == 1
    v, probs = check(report, base, campaign=folder)
    assert not v.valid and "missing signature: the audit trail" in probs and "'approved'" in probs
    sign_report(report, base["qa"], "approved")  # signing again: valid, the loss noted
    v, probs = check(report, base, campaign=folder)
    assert v.valid, probs
    assert any("the same key signed the same meaning again" in n for n in v.notes) or \
        len(v.signatures) == 2  # (or signed within the same second: the very same statement)


def test_failed_audit_entry_leaves_no_signature(base, camp):
    folder, report = camp

    def store_full(env):
        raise IntegrityError("disk full")

    with pytest.raises(IntegrityError):
        add_signature(report, base["qa"], "approved", record=store_full)
    assert len(envelopes(report)) == 1


def test_unrecorded_envelope_is_named_and_can_be_dropped(base, camp):
    folder, report = camp
    add_signature(report, base["qa"], "approved")  # as an interrupted older fieldcal left it
    v, probs = check(report, base, campaign=folder)
    assert not v.valid and "signature 2: campaign mismatch: this signature is not in" in probs
    dropped = drop_unrecorded(report, actor="os:tester", reason="left by a crash")
    assert [(d["n"], d["meaning"]) for d in dropped] == [(2, "approved")]
    v, probs = check(report, base, campaign=folder)
    assert v.valid, probs
    with Store.open(folder / "fieldcal.db") as st:
        e = st.audit_entries()[-1]
        assert st.verify() == []
    assert e.action == "signature_dropped" and e.detail["reason"] == "left by a crash"
    assert drop_unrecorded(report) == []


def test_signature_dated_in_the_future_is_refused(base, camp):
    _, report = camp
    add_signature(report, base["qa"], "approved", signed_at="2099-01-01T00:00:00Z")
    v, probs = check(report, base)
    assert not v.valid and "signature 2 " in probs and "dated in the future" in probs


def test_duplicated_approval_is_reported_once(base, camp):
    folder, report = camp
    sign_report(report, base["qa"], "approved")
    envs = envelopes(report)
    write_envelopes(report, envs + [envs[-1]])
    v, probs = check(report, base, campaign=folder)
    assert not v.valid and "signature 3: a duplicate of signature 2" in probs
    assert [s.meaning for s in v.signatures] == ["prepared", "approved"]


def test_removed_approval_is_found_with_the_campaign(base, camp):
    folder, report = camp
    sign_report(report, base["qa"], "approved")
    write_envelopes(report, envelopes(report)[:1])
    v, probs = check(report, base)
    assert v.valid and "backdated" in " ".join(v.notes)  # offline it cannot be told
    v, probs = check(report, base, campaign=folder)
    assert not v.valid and "missing signature" in probs and "'approved' by Quinn QA" in probs


def test_revoked_key_backdated_to_its_earlier_signature(base, camp, tmp_path):
    """QA reviewed at T; the key is revoked later; whoever holds it signs 'approved' dated T.
    Offline the keyring accepts it (the key was valid at T); the audit trail does not."""
    import yaml

    folder, report = camp
    _, info = sign_report(report, base["qa"], "reviewed")
    t = info["signed_at"]
    add_signature(report, base["qa"], "approved", signed_at=t)
    doc = yaml.safe_load(base["ring"].read_text())
    for k in doc["keys"]:
        if k["id"] == "qa":
            k.update(revoked_at="2030-01-01T00:00:00Z", revoked_reason="laptop stolen")
    ring = tmp_path / "revoked.yaml"
    ring.write_text(yaml.safe_dump(doc))
    v, probs = check(report, base, ring=ring)
    assert v.valid, probs
    assert any("cannot be proven wrong offline" in n for n in v.notes)
    v, probs = check(report, base, campaign=folder, ring=ring)
    assert not v.valid and "signature 3: campaign mismatch: this signature is not in" in probs
    assert "signature 2" not in probs


def test_verify_output_says_backdating_needs_the_campaign(base, camp, capsys):
    from fieldcal.cli import main

    _, report = camp
    assert main(["verify", str(report), "--keyring", str(base["ring"])]) == 0
    err = capsys.readouterr().err
    assert "note: signing times are each signer's own claim" in err


def test_private_key_readable_by_others_is_refused(base, tmp_path):
    kd = tmp_path / "k"
    info = keys.new_key("x", "X Person", "pw", ("prepared",), kd)
    os.chmod(info.path, 0o644)
    with pytest.raises(SignatureError, match="mode 0644") as err:
        keys.load_signer("x", "pw", kd)
    assert err.value.hint == f"chmod 600 {info.path}"
    os.chmod(info.path, 0o600)
    assert keys.load_signer("x", "pw", kd).key_id == info.key_id


def _alter(folder):
    db = folder / "fieldcal.db"
    c = sqlite3.connect(db, isolation_level=None)
    c.execute("DROP TRIGGER observations_no_update")
    c.execute("CREATE TRIGGER observations_no_update BEFORE UPDATE ON observations BEGIN "
              "SELECT 1; END")
    c.execute("UPDATE observations SET x = x + 0.5 WHERE id = 1")
    c.close()


def test_altered_store_is_refused_by_run_report_sign_and_verify(base, camp, capsys):
    from fieldcal.cli import main

    folder, report = camp
    _alter(folder)
    for argv in (["run", str(folder)], ["report", str(folder), "-o", str(folder / "x.xlsx")],
                 ["verify", str(report), "--keyring", str(base["ring"]), "--campaign",
                  str(folder)]):
        assert main(argv) == 1, argv
        err = capsys.readouterr().err
        assert "the store was altered or damaged" in err and "observations_no_update" in err
    with pytest.raises(IntegrityError, match="import 1: content differs"):
        sign_report(report, base["qa"], "approved")
    assert not (folder / "x.xlsx").exists() and len(envelopes(report)) == 1


def test_signing_writes_a_checkpoint_that_anchors_the_head(base, camp):
    from fieldcal.app.campaigns import verify
    from fieldcal.store import anchors

    folder, report = camp
    sign_report(report, base["qa"], "approved")
    _, problems, info = verify(folder, load_keyring(base["ring"]))
    assert problems == [] and info["checkpoints"][-1]["key_id"] == base["qa"].key_id
    assert info["checkpoints"][-1]["head"] == info["audit_head"]
    # rewrite history wholesale (an older copy, with a fresh head file): the checkpoint shows it
    anchors.head_path(folder / "fieldcal.db").unlink()
    db = folder / "fieldcal.db"
    c = sqlite3.connect(db, isolation_level=None)
    c.execute("DROP TRIGGER audit_no_delete")
    c.execute("DELETE FROM audit WHERE seq = (SELECT max(seq) FROM audit)")
    c.close()
    _, problems, _ = verify(folder)
    assert any("checkpoints: line" in p and "does not hold" in p for p in problems), problems
    # an edited checkpoint line no longer verifies
    cp = anchors.checkpoints_path(db)
    rec = json.loads(cp.read_text().splitlines()[-1])
    rec["statement"]["seq"] -= 1
    cp.write_text(json.dumps(rec) + "\n")
    _, problems, _ = verify(folder)
    assert any("signature invalid" in p for p in problems), problems


def test_checkpoint_by_a_key_outside_the_keyring(base, camp, tmp_path):
    from fieldcal.app.campaigns import checkpoint, verify

    folder, _ = camp
    eve = keys.new_key("eve", "Eve", "pw", ("prepared",), tmp_path / "ek")
    checkpoint(folder, keys.load_signer("eve", "pw", tmp_path / "ek"))
    _, problems, _ = verify(folder, load_keyring(base["ring"]))
    assert any(f"key {eve.key_id}" in p and "not in the keyring" in p for p in problems)


def test_sig_file_payload_is_decodable(base, camp):
    _, report = camp
    stmt = json.loads(base64.b64decode(envelopes(report)[0]["payload"]))
    assert stmt["predicate"]["meaning"] == "prepared"


def test_report_reads_one_snapshot(camp, monkeypatch):
    """A run committing while a report gathers: the report shows the store as of one moment,
    its basis head and its observations agree (nothing newer than the head)."""
    from fieldcal.report.data import basis, gather

    folder, _ = camp
    with Store.open(folder / "fieldcal.db") as st:
        entries = st.audit_entries()
        head_before = entries[basis(entries) - 1].hash
        n_obs = len(st.observations())
    orig = Store.latest_step
    written = []

    def racing(self, *a, **k):
        if not written:  # a concurrent writer commits a new import mid-report
            with Store.open(folder / "fieldcal.db") as w:
                imp = w.imports()[0]
                written.append(w.add_import(imp.procedure, imp.station, None, imp.raw_sha256,
                                            imp.fmt, imp.units, [{"point": "RACE", "round": 1,
                                            "x": 1.0, "y": 2.0, "z": 3.0, "line": 1,
                                            "text": "RACE 1 2 3"}], actor="racer"))
        return orig(self, *a, **k)

    monkeypatch.setattr(Store, "latest_step", racing)
    data = gather(folder)
    assert written and data.basis_head == head_before
    assert len(data.observations) == n_obs
    assert all(o.point != "RACE" for o in data.observations)
    with Store.open(folder / "fieldcal.db", readonly=True) as st:
        assert any(o.point == "RACE" for o in st.observations())


def test_checkpoint_commands(base, camp, capsys, monkeypatch):
    from fieldcal.cli import main
    from fieldcal.store import anchors

    folder, _ = camp
    monkeypatch.setenv("FIELDCAL_PASSPHRASE", "pw-op")
    assert main(["campaign", "checkpoint", str(folder), "--key", "op", "--key-dir",
                 str(base["kd"])]) == 0
    assert "signed by key" in capsys.readouterr().out
    assert main(["run", str(folder), "--checkpoint-key", "op", "--key-dir", str(base["kd"])]) in (0, 1)
    recs, bad = anchors.read_checkpoints(folder / "fieldcal.db")
    assert bad == [] and len(recs) >= 3  # report --sign, campaign checkpoint, run
    capsys.readouterr()
    assert main(["campaign", "verify", str(folder), "--keyring", str(base["ring"])]) == 0
    assert "signed checkpoint(s)" in capsys.readouterr().out


def test_guide_refuses_an_altered_store(camp):
    import io

    from fieldcal.guide.session import run_guide

    folder, _ = camp
    _alter(folder)
    with pytest.raises(IntegrityError, match="observations_no_update"):
        run_guide(folder, plain=True, stdin=io.StringIO("quit\n"))
