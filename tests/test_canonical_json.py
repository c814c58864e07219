"""One canonical JSON (fieldcal/store/audit.py); the stored digests keep their exact bytes.

The pinned hex values were computed with the two encodings as they were before they were
merged into one function: the step reuse digests escape non-ASCII text (\\uXXXX), the audit
chain and record digests keep it as UTF-8. Changing either would make every stored step of
every campaign run again, or break every stored audit chain.
"""

from fieldcal.procedure.run import step_digest
from fieldcal.store.audit import canonical_json, digest

OBJ = {"step": {"id": "measure-out", "title": "Mesure extérieure – Ω", "points": ["ERS1", "Größe"]},
       "upstream": {"a": None}, "rounds": [1.5, -0.0, 3]}


def test_step_reuse_digest_of_non_ascii_text_is_pinned():
    assert step_digest(OBJ) == "6e659897e64d7023bc42190507c61cc96b51b6eb187d91a827688b583be77fd4"
    assert "\\u00e9" in canonical_json(OBJ, ascii_only=True)


def test_audit_digest_of_non_ascii_text_is_pinned():
    assert digest(OBJ) == "6061c4acd65e4284c0dd604de09701cf0223ab2fd2cf3f8280dea2eb24a75020"
    assert "é" in canonical_json(OBJ)


def test_canonical_json_is_sorted_and_compact():
    assert canonical_json({"b": [1, 2.5], "a": "x"}) == '{"a":"x","b":[1,2.5]}'

