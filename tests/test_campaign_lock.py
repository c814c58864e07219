"""One run per campaign at a time: a second `fieldcal run` waits for the campaign lock and then
finds its steps done; a guided session refuses instead of waiting; and `batch --jobs 1` runs the
campaigns one after another in this process (docs/architecture.md, fieldcal/app/campaigns.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from campaign_helpers import make_campaign, seed_site

from fieldcal.app import batch as batch_service
from fieldcal.app.campaigns import campaign_lock, run
from fieldcal.cli import main
from fieldcal.errors import InputError
from fieldcal.procedure.run import outcome_exit_code

pytestmark = pytest.mark.skipif(not hasattr(os, "fork") or sys.platform == "win32",
                                reason="the campaign lock is POSIX flock")

WAITING = "waiting: another fieldcal run or guided session is using"


@pytest.fixture(scope="module")
def done_campaign(tmp_path_factory):
    """A simulated campaign run once to the end (every step recorded): (folder, RunReport)."""
    folder = make_campaign(tmp_path_factory.mktemp("lock"), seed_site(seed=6))
    first = run(folder)
    assert first.steps and not any(s.reused for s in first.steps)
    return folder, first


def test_a_second_run_waits_for_the_lock_then_finds_its_steps_done(done_campaign):
    folder, first = done_campaign
    with campaign_lock(folder):  # another run holds the campaign
        proc = subprocess.Popen([sys.executable, "-m", "fieldcal", "run", str(folder), "--json"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=dict(os.environ, NO_COLOR="1"))
        try:
            seen = []
            for line in proc.stderr:  # blocks until the run says it waits (or ends: EOF)
                seen.append(line)
                if WAITING in line:
                    break
            assert any(WAITING in s for s in seen), "".join(seen)
            assert proc.poll() is None  # it cannot go on while the lock is held here
        except BaseException:
            proc.kill()
            proc.wait()
            raise
    out, err = proc.communicate(timeout=600)  # the lock is released: the run goes on
    report = json.loads(out)
    assert proc.returncode == outcome_exit_code(first.outcome), err
    assert report["steps"] and all(s["reused"] for s in report["steps"])
    assert [s["outcome"] for s in report["steps"]] == [s.outcome for s in first.steps]


def test_a_guided_session_refuses_while_the_campaign_is_locked(done_campaign, capsys):
    folder, _ = done_campaign
    with campaign_lock(folder):
        rc = main(["guide", str(folder), "--plain"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "another fieldcal session or run is using this campaign" in err
    assert "finish or quit the other session first" in err


def test_the_lock_refuses_without_waiting_and_is_free_again_after_release(tmp_path):
    with campaign_lock(tmp_path):
        with pytest.raises(InputError, match="another fieldcal session or run") as exc:
            with campaign_lock(tmp_path, wait=False):
                pass
        assert exc.value.context == str(tmp_path)
    with campaign_lock(tmp_path, wait=False):  # released: taken at once
        pass


def test_batch_jobs_1_runs_in_this_process_in_order_and_survives_a_failure(tmp_path, capsys, monkeypatch):
    good = make_campaign(tmp_path, seed_site(seed=6), "good")
    bad = tmp_path / "broken"
    bad.mkdir()
    (bad / "campaign.yaml").write_text("campaign: X\nnot valid: [\n")
    calls = []
    real = batch_service.run_one_for_batch

    def recording(folder, *args, **kwargs):
        calls.append((folder, os.getpid()))
        return real(folder, *args, **kwargs)

    monkeypatch.setattr(batch_service, "run_one_for_batch", recording)
    rc = main(["batch", str(good), str(bad), str(good), "--jobs", "1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert calls == [(str(good), os.getpid()), (str(bad), os.getpid()), (str(good), os.getpid())]
    assert [c["folder"] for c in out["campaigns"]] == [str(good), str(bad), str(good)]
    assert [c["outcome"] for c in out["campaigns"]] == ["warn", "error", "warn"]  # warn: containment
    assert "campaign.yaml:3:1: not valid YAML" in out["campaigns"][1]["message"]
    assert (out["failed"], out["total"]) == (1, 3)


def test_batch_jobs_1_prints_a_table_and_exits_1_on_a_failure(tmp_path, capsys):
    good = make_campaign(tmp_path, seed_site(seed=7), "good")
    bad = tmp_path / "missing"  # no campaign.yaml at all
    rc = main(["batch", str(good), str(bad), "--jobs", "1"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "good" in out and "missing" in out and "error" in out
