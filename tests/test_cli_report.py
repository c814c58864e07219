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
    from fieldcal.demo import run_demo

    folder, _, _ = run_demo(tmp_path_factory.mktemp("cli") / "demo")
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
    assert set(v) == {"valid", "report_sha256", "signatures", "problems"}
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

    from fieldcal.report import demo_sign

    folder = tmp_path / "d"
    shutil.copytree(demo, folder)
    rep, sig, key_id = demo_sign(folder)
    assert rep.is_file() and sig.is_file() and len(key_id) == 16
    rc, out, _ = run(capsys, "verify", str(rep), "--keyring", str(folder / "keyring.yaml"),
                     "--campaign", str(folder), "--json")
    assert rc == 0 and json.loads(out)["signatures"][0]["key_id"] == key_id
