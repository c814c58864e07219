"""The campaign store (stdlib sqlite3): the only part of fieldcal that writes SQL.

    from fieldcal.store import Store
    with Store.open(campaign_dir / DB_FILENAME, create=True) as st:
        sha = st.add_raw_file("st1.txt", data)
        import_id = st.add_import("proc", "ST1", 1, sha, "sa-txt", "mm", observations)
        problems = st.verify()          # [] when the store is sound
"""

# The names below load on first use (PEP 562), so that a module needing only
# fieldcal.store.audit (the report digest, hence `fieldcal verify REPORT`) does not import
# sqlite3, the schema and the store classes: docs/startup-and-import.md.
_EXPORTS = {
    "GENESIS": "audit", "AuditEntry": "audit", "canonical_json": "audit", "digest": "audit",
    "OUTCOMES": "store", "Store": "store",
    "BUSY_TIMEOUT_S": "connection", "DB_FILENAME": "connection",
    "SCHEMA_VERSION": "migrations",
    "FieldRow": "rows", "ImportRow": "rows", "LevelRow": "rows",
    "ObservationRow": "rows", "StepRun": "rows",
}

__all__ = ["Store", "ImportRow", "ObservationRow", "StepRun", "LevelRow", "FieldRow",
           "AuditEntry", "DB_FILENAME", "BUSY_TIMEOUT_S", "SCHEMA_VERSION", "OUTCOMES",
           "GENESIS", "canonical_json", "digest"]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'fieldcal.store' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f"fieldcal.store.{module}"),
                    "LATEST" if name == "SCHEMA_VERSION" else name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
