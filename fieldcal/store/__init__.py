"""The campaign store (stdlib sqlite3): the only part of fieldcal that writes SQL.

    from fieldcal.store import Store
    with Store.open(campaign_dir / DB_FILENAME, create=True) as st:
        sha = st.add_raw_file("st1.txt", data)
        import_id = st.add_import("proc", "ST1", 1, sha, "sa-txt", "mm", observations)
        problems = st.verify()          # [] when the store is sound
"""

from fieldcal.store.audit import GENESIS, AuditEntry, canonical_json, digest
from fieldcal.store.connection import BUSY_TIMEOUT_S, DB_FILENAME
from fieldcal.store.migrations import LATEST as SCHEMA_VERSION
from fieldcal.store.rows import FieldRow, ImportRow, LevelRow, ObservationRow, StepRun
from fieldcal.store.store import OUTCOMES, Store

__all__ = ["Store", "ImportRow", "ObservationRow", "StepRun", "LevelRow", "FieldRow",
           "AuditEntry", "DB_FILENAME", "BUSY_TIMEOUT_S", "SCHEMA_VERSION", "OUTCOMES",
           "GENESIS", "canonical_json", "digest"]
