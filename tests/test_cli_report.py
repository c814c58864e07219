"""CLI: fieldcal keys new/list/export, report --sign, sign, verify (--json), demo_sign."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml

from fieldcal.cli import main


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from fieldcal.app.demo import run_demo

    folder, _, _ = run_demo(tmp_path_factory.mktemp("cli") / "demo", 6)
    return folder


@pytest.fixture
def cfg(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("FIELDCAL_PASSPHRASE", "correct horse")
    return tmp_path


def run(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_help_does_not_import_openpyxl_or_cryptography():
    code = ("import sys\nfrom fieldcal.cli import main\nmain(['--help'])\n"
            "print('HEAVY=' + ','.join(m for m in ('openpyxl', 'cryptography', 'numpy') "
            "if m in sys.modules))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.stdout.rstrip().endswith("HEAVY="), res.stdout + res.stderr


@pytest.mark.parametrize("argv", [["report"], ["sign"], ["verify"], ["keys", "new"],
                                  ["keys", "list"], ["keys", "export"], ["keys"]])
def test_help_ends_with_example(capsys, argv):
    rc, out, _ = run(capsys, *argv, "--help")
    assert rc == 0 and "Example: fieldcal" in out


def test_keys_new_list_export(capsys, cfg):
    rc, out, _ = run(capsys, "keys", "new", "--id", "jqi", "--name", "Jane Q. Inspector",
                     "--meanings", "prepared", "--json")
    assert rc == 0
    info = json.loads(out)
    assert info["path"].startswith(str(cfg / "xdg" / "fieldcal" / "keys"))
    assert (os.stat(info["path"]).st_mode & 0o777) == 0o600
    rc, out, _ = run(capsys, "keys", "list")
    assert rc == 0 and info["key_id"] in out and "Jane Q. Inspector" in out
    rc, out, _ = run(capsys, "keys", "export", "jqi")
    ring = yaml.safe_load(out)
    assert ring["keyring"] == 1 and ring["keys"][0]["key_id"] == info["key_id"]
    assert ring["keys"][0]["meanings"] == ["prepared"]
    rc, _, err = run(capsys, "keys", "new", "--id", "jqi", "--name", "J")
    assert rc == 2 and "exists already" in err and "never reused" in err
    rc, _, err = run(capsys, "keys", "export", "nobody")
    assert rc == 2 and "no key 'nobody'" in err


def test_report_sign_verify_roundtrip(capsys, cfg, demo):
    assert run(capsys, "keys", "new", "--id", "op", "--name", "Olga Operator",
               "--meanings", "prepared")[0] == 0
    assert run(capsys, "keys", "new", "--id", "qa", "--name", "Quinn QA",
               "--meanings", "approved")[0] == 0
    ring = cfg / "ring.yaml"
    ring.write_text(run(capsys, "keys", "export", "op", "qa")[1])
    rc, out, err = run(capsys, "report", str(demo), "--sign", "op", "--meaning", "prepared",
                       "--json")
    assert rc == 0, err
    rep = json.loads(out)
    path = rep["report"]
    assert path.endswith(f"reports/{rep['report_id']}.xlsx") and rep["verdict"] in ("pass", "warn")
    rc, out, err = run(capsys, "sign", path, "--key", "qa", "--meaning", "approved")
    assert rc == 0 and "detached signature" in err
    rc, out, err = run(capsys, "verify", path, "--keyring", str(ring), "--campaign", str(demo),
                       "--json")
    assert rc == 0, out
    v = json.loads(out)
    assert v["valid"] and [s["meaning"] for s in v["signatures"]] == ["prepared", "approved"]
    assert set(v) == {"valid", "report_sha256", "signatures", "problems", "warnings", "notes"}
    assert v["warnings"] == []
    with open(path, "r+b") as fh:  # tamper: one byte
        fh.seek(200)
        b = fh.read(1)
        fh.seek(200)
        fh.write(bytes([b[0] ^ 0xFF]))
    rc, out, err = run(capsys, "verify", path, "--keyring", str(ring))
    assert rc == 1 and "NOT VALID" in out and "problem: signature 1: bytes altered" in err


def test_report_flag_errors(capsys, cfg, demo):
    rc, _, err = run(capsys, "report", str(demo), "--sign", "x")
    assert rc == 2 and "--meaning" in err
    rc, _, err = run(capsys, "report", str(demo), "--supersedes", "FC-1")
    assert rc == 2 and "reason" in err
    rc, _, err = run(capsys, "report", str(cfg / "nowhere"))
    assert rc == 2 and "no such campaign folder" in err


def test_verify_without_signature(capsys, cfg, demo, tmp_path):
    rc, out, _ = run(capsys, "report", str(demo), "-o", str(tmp_path / "u.xlsx"), "--json")
    rc, out, err = run(capsys, "verify", str(tmp_path / "u.xlsx"), "--json")
    assert rc == 1 and json.loads(out)["problems"][0].startswith("no signature")


def test_demo_sign(demo, tmp_path, capsys):
    import shutil

    from fieldcal.report.writer import demo_sign

    folder = tmp_path / "d"
    shutil.copytree(demo, folder)
    rep, sig, key_id = demo_sign(folder)
    assert rep.is_file() and sig.is_file() and len(key_id) == 16
    rc, out, _ = run(capsys, "verify", str(rep), "--keyring", str(folder / "keyring.yaml"),
                     "--campaign", str(folder), "--json")
    assert rc == 0 and json.loads(out)["signatures"][0]["key_id"] == key_id


def test_keys_new_without_tty_or_passphrase_is_a_one_line_error(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "FIELDCAL_PASSPHRASE"}
    env["XDG_CONFIG_HOME"] = str(tmp_path)
    p = subprocess.run([sys.executable, "-m", "fieldcal", "keys", "new", "--id", "a", "--name", "A B"],
                       env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("error: no passphrase") and "FIELDCAL_PASSPHRASE" in p.stderr
    assert "Warning" not in p.stderr and "Traceback" not in p.stderr


def test_keys_new_needs_12_characters(capsys, cfg, monkeypatch):
    monkeypatch.setenv("FIELDCAL_PASSPHRASE", "short pass")
    rc, _, err = run(capsys, "keys", "new", "--id", "a", "--name", "A B")
    assert rc == 2 and "at least 12" in err


def test_four_eyes_warning_and_fail_approval_needs_reason(capsys, cfg, tmp_path):
    from campaign_helpers import make_campaign, seed_site, with_station

    rc, _, _ = run(capsys, "keys", "new", "--id", "jqi", "--name", "Jane Q. Inspector")
    assert rc == 0
    # a campaign whose external field fails (round 2 of OUT moved 0.5 mm): verdict FAIL
    site = with_station(seed_site(seed=6), "external-field", "OUT", bad_round=2, bad_offset_mm=0.5)
    folder = make_campaign(tmp_path, site)
    assert run(capsys, "run", str(folder))[0] == 1
    rc, out, _ = run(capsys, "report", str(folder), "-o", str(tmp_path / "r.xlsx"), "--sign", "jqi",
                     "--meaning", "prepared", "--json")
    assert rc == 0 and json.loads(out)["verdict"] == "fail"
    rc, _, err = run(capsys, "sign", str(tmp_path / "r.xlsx"), "--key", "jqi", "--meaning", "approved",
                     "--campaign", str(folder))
    assert rc == 2 and "verdict is FAIL" in err and "--reason" in err
    rc, out, err = run(capsys, "sign", str(tmp_path / "r.xlsx"), "--key", "jqi", "--meaning", "approved",
                       "--campaign", str(folder), "--reason", "deviation agreed with the customer", "--json")
    assert rc == 0 and "four-eyes: Jane Q. Inspector both prepared and approved" in err
    assert json.loads(out)["warnings"] and "four-eyes" in json.loads(out)["warnings"][0]
    rc, out, _ = run(capsys, "keys", "export", "jqi")
    (tmp_path / "ring.yaml").write_text(out)
    rc, out, err = run(capsys, "verify", str(tmp_path / "r.xlsx"), "--keyring", str(tmp_path / "ring.yaml"), "--json")
    v = json.loads(out)
    assert rc == 0 and v["valid"] and any("four-eyes" in w for w in v["warnings"])
    rc, out, err = run(capsys, "verify", str(tmp_path / "r.xlsx"), "--keyring", str(tmp_path / "ring.yaml"))
    assert "warning: four-eyes" in err
    # approving at write time follows the same rule, and leaves no file behind
    rc, _, err = run(capsys, "report", str(folder), "-o", str(tmp_path / "r2.xlsx"), "--sign", "jqi",
                     "--meaning", "approved")
    assert rc == 2 and "verdict is FAIL" in err and not (tmp_path / "r2.xlsx").exists()
