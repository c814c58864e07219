"""batch: reports and signatures in the workers, a killed worker costs only its campaign,
workers end with their parent, and killed writers' temp files are cleaned on the next run."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from campaign_helpers import make_campaign, seed_site

from fieldcal.cli import main

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("batch")
    return tmp, [make_campaign(tmp, seed_site(seed=6 + k), f"c{k}") for k in range(3)]


def test_batch_reports_and_signs_in_the_workers(campaigns, monkeypatch, capsys):
    tmp, folders = campaigns
    keys = tmp / "keys"
    monkeypatch.setenv("FIELDCAL_PASSPHRASE", "batch-test-passphrase")
    assert main(["keys", "new", "--id", "bt", "--name", "Batch Tester", "--dir", str(keys)]) == 0
    (tmp / "ring.yaml").write_text(_keyring(keys, capsys))
    capsys.readouterr()
    rc = main(["batch", *map(str, folders), "--jobs", "2", "--report", "--sign", "bt", "--meaning", "prepared",
               "--key-dir", str(keys), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc in (0, 1) and out["total"] == 3
    for folder, c in zip(folders, out["campaigns"]):
        assert c["outcome"] != "error", c
        report = Path(c["report"])
        assert report.parent == folder / "reports" and report.name == f"{c['report_id']}.xlsx"
        assert Path(c["signature"]) == report.with_name(report.name + ".sig.json")
        assert main(["verify", str(report), "--keyring", str(tmp / "ring.yaml"), "--campaign", str(folder),
                     "--json"]) == 0, capsys.readouterr()
        assert json.loads(capsys.readouterr().out)["valid"] is True


def _keyring(keys, capsys) -> str:
    capsys.readouterr()
    assert main(["keys", "export", "bt", "--dir", str(keys)]) == 0
    return capsys.readouterr().out


def test_a_wrong_passphrase_stops_the_batch_before_any_campaign(campaigns, monkeypatch, capsys):
    tmp, folders = campaigns
    keys = tmp / "keys2"
    monkeypatch.setenv("FIELDCAL_PASSPHRASE", "the-right-one")
    assert main(["keys", "new", "--id", "bt2", "--name", "Batch Tester", "--dir", str(keys)]) == 0
    monkeypatch.setenv("FIELDCAL_PASSPHRASE", "a-wrong-one")
    before = [sorted((f / "reports").glob("*.xlsx")) for f in folders]
    capsys.readouterr()
    rc = main(["batch", *map(str, folders[:2]), "--jobs", "2", "--report", "--sign", "bt2", "--meaning",
               "prepared", "--key-dir", str(keys)])
    assert rc == 2 and "wrong passphrase" in capsys.readouterr().err
    assert [sorted((f / "reports").glob("*.xlsx")) for f in folders] == before


def test_batch_sign_needs_report_and_meaning(campaigns, capsys):
    _, folders = campaigns
    assert main(["batch", str(folders[0]), "--sign", "bt", "--meaning", "prepared"]) == 2
    assert main(["batch", str(folders[0]), "--report", "--sign", "bt"]) == 2
    assert "--meaning" in capsys.readouterr().err


def test_a_killed_worker_costs_only_its_campaign(campaigns, monkeypatch):
    # the workers are forked: they inherit this patched run, which SIGKILLs its own process
    # on the marked campaign (the test's hook; fieldcal has none)
    from fieldcal.app import batch as service

    _, folders = campaigns
    marked = str(folders[1])
    real_run = service.run

    def run(folder, *a, **kw):
        if str(folder) == marked:
            os.kill(os.getpid(), signal.SIGKILL)
        return real_run(folder, *a, **kw)

    monkeypatch.setattr(service, "run", run)
    results = service.batch([str(f) for f in folders] + [str(folders[0])], jobs=2)
    assert [r.folder for r in results] == [str(f) for f in folders] + [str(folders[0])]
    assert results[1].outcome == "error" and "SIGKILL" in results[1].message
    assert all(r.outcome in ("pass", "warn", "fail") for k, r in enumerate(results) if k != 1)


DRIVER = textwrap.dedent("""
    import os, sys, threading
    from fieldcal.app import batch as service

    fd = int(sys.argv[1])

    def run(folder, *a, **kw):          # a campaign that takes for ever
        os.write(fd, f"{os.getpid()}\\n".encode())
        threading.Event().wait()

    service.run = run
    service.batch(sys.argv[2:], jobs=2)
""")


def test_workers_end_when_the_batch_parent_is_killed(campaigns):
    _, folders = campaigns
    r, w = os.pipe()
    parent = subprocess.Popen([sys.executable, "-c", DRIVER, str(w), *map(str, folders[:2])], pass_fds=(w,),
                              cwd=ROOT)
    os.close(w)  # from here only the driver and its workers hold the write end
    got = b""
    while got.count(b"\n") < 2:  # both workers are running a campaign
        ready, _, _ = select.select([r], [], [], 120)
        assert ready, "the workers did not start"
        chunk = os.read(r, 100)
        assert chunk, "the driver ended early"
        got += chunk
    workers = [int(x) for x in got.split()]
    # pidfds become readable when the process exits (Linux >= 5.3): an event, not a sleep
    pidfds = [os.pidfd_open(pid) for pid in workers] if hasattr(os, "pidfd_open") else []
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    for fd in pidfds:
        ready, _, _ = select.select([fd], [], [], 120)
        assert ready, "a worker outlived the batch parent"
        os.close(fd)
    # and EOF on the pipe: no process holding its write end (the workers) is left
    ready, _, _ = select.select([r], [], [], 120)
    assert ready and os.read(r, 100) == b"", "a worker outlived the batch parent"
    os.close(r)


def test_killed_writers_temp_files_are_cleaned_on_the_next_run(campaigns):
    import fcntl

    from fieldcal.app import campaigns as service

    _, folders = campaigns
    reports = folders[2] / "reports"
    reports.mkdir(exist_ok=True)
    stale = reports / ".FC-0000000000000000.xlsx.k1ll3d_x.tmp"
    stale.write_bytes(b"half a report")
    live = folders[2] / ".campaign.yaml.w0rk1ng_.tmp"
    live.write_bytes(b"being written")
    other = reports / "notes.tmp"  # not an atomic-write temp name: never touched
    other.write_bytes(b"mine")
    with open(live, "rb") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)  # a live writer holds its temp file's lock
        service.run(folders[2])
        assert live.exists()
    assert not stale.exists() and other.exists()
    live.unlink()
