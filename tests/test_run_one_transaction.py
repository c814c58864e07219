"""A batch run commits its records in one transaction (docs/performance.md): the same
records, results and a sound store as a run committing step by step."""

from __future__ import annotations

import shutil

from fieldcal.app.campaigns import run
from fieldcal.store import Store, anchors
from tests.campaign_helpers import make_campaign, seed_site


def records(folder):
    with Store.open(folder / "fieldcal.db", readonly=True) as st:
        entries = st.audit_entries()
        return ([(e.actor, e.action) for e in entries], st.fields(), st.verify(),
                anchors.read_head(st.path).hash == entries[-1].hash)


def test_one_transaction_gives_the_same_run(tmp_path):
    a = make_campaign(tmp_path, seed_site(seed=7), "a")
    b = tmp_path / "b"
    shutil.copytree(a, b)
    rep_a = run(a)
    rep_b = run(b, one_transaction=True)
    assert rep_a.to_json() == rep_b.to_json()
    ra, rb = records(a), records(b)
    assert ra[0] == rb[0] and ra[1] == rb[1]  # the same entries in the same order, the same fields
    assert ra[2] == rb[2] == [] and ra[3] and rb[3]  # sound, head file at the chain's head
    again = run(b, one_transaction=True)  # resumes: every step reused, nothing new recorded
    assert all(s.reused for s in again.steps) and records(b)[0] == rb[0]
