"""`fieldcal campaign verify`: a campaign's store checked against its audit chain and anchors.

Light on purpose (start-up time, docs/startup-and-import.md): it reads from campaign.yaml only
the campaign's name and imports no pydantic, numpy or step kinds. The store is the subject of
the check; a manifest that no longer validates is for ``fieldcal run`` to report.
"""

from __future__ import annotations

from pathlib import Path

from fieldcal.campaign.folder import STORE, read_manifest
from fieldcal.errors import RecipeError, StoreError
from fieldcal.report.checkpoints import check_checkpoints
from fieldcal.store import anchors
from fieldcal.store.store import Store


def campaign_name(folder) -> str:
    """The ``campaign`` of a folder's campaign.yaml (the checks of fieldcal.campaign.folder)."""
    path, data, _ = read_manifest(folder)
    name = data.get("campaign")
    if isinstance(name, bool) or not isinstance(name, (str, int, float)) or not str(name).strip():
        raise RecipeError("campaign.yaml has no campaign name (campaign: ID)", context=f"{path}:1")
    return str(name)


def verify(folder, keyring=None) -> tuple[str, list[str], dict]:
    """integrity_check, foreign keys, the schema, the audit chain and its anchors (head file,
    signed checkpoints, checked against ``keyring`` when given), the raw blobs and every
    record. Returns (campaign name, problems ([] when fine), info). Opens the store read-only."""

    name = campaign_name(folder)
    store_path = Path(folder) / STORE
    if not store_path.exists() and not anchors.lost_history(store_path):
        raise StoreError("no campaign store yet", context=str(store_path), hint="fieldcal run DIR creates it")
    with Store.open(store_path, create=False, readonly=True) as store, store.snapshot():
        problems = store.verify()
        info = {"audit_entries": len(store.audit_entries()), "audit_head": store.audit_head(),
                "imports": len(store.imports(include_superseded=True)),
                "observations": len(store.observations(include_superseded=True))}
    cp_problems, cps = check_checkpoints(store_path, keyring)
    try:
        head = anchors.read_head(store_path)
    except ValueError:
        head = None  # reported by store.verify
    info["head_file"] = None if head is None else {"seq": head.seq, "hash": head.hash, "at": head.at}
    info["checkpoints"] = cps
    return name, problems + cp_problems, info
