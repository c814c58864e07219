"""Hash-chain helpers for the campaign audit trail.

Each audit entry's hash covers the previous entry's hash, so editing, inserting or
deleting any entry breaks every hash after it:

    hash_n = sha256( canonical_json([prev_hash, seq, created_at, actor, action, detail]) )

with ``prev_hash`` of the first entry = GENESIS (64 zeros). Records written by the store
(imports, step runs, fields ...) put a digest of their content into the detail of their
audit entry, so ``record_digest`` recomputed from the tables must match the chain.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from fieldcal.errors import StoreError

GENESIS = "0" * 64


@dataclass(frozen=True)
class AuditEntry:
    """One link of the chain. ``detail`` is the decoded JSON object."""

    seq: int
    prev_hash: str
    created_at: str
    actor: str
    action: str
    detail: dict
    hash: str


def utc_now(whole_seconds: bool = False) -> str:
    """The one clock: UTC time as ISO-8601 with a 'Z', with microseconds
    (2024-05-01T12:00:00.123456Z: the store, the audit trail) or in whole seconds
    (2024-05-01T12:00:00Z: signatures and keys)."""
    now = datetime.now(UTC)
    return now.strftime("%Y-%m-%dT%H:%M:%SZ" if whole_seconds else "%Y-%m-%dT%H:%M:%S.%fZ")


def whole_seconds(stamp: str) -> str:
    """A :func:`utc_now` time in whole seconds (the same instant, truncated)."""
    return stamp[:19] + "Z"


def canonical_json(obj: Any, *, ascii_only: bool = False, default=None) -> str:
    """Canonical JSON, the one encoding behind every digest and signature: sorted keys, no
    spaces, text kept as UTF-8 (``ascii_only``: non-ASCII text escaped as \\uXXXX, the
    encoding of the step reuse digests).

    Floats use Python's shortest round-trip repr, so they decode bit-exact. ``default``
    turns what JSON cannot encode into something it can; without it such a value raises
    StoreError.
    """
    try:
        enc = _CANONICAL.get((bool(ascii_only), default))  # json.dumps would build it anew each call
        if enc is not None:
            return enc.encode(obj)
        return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=ascii_only, default=default)
    except (TypeError, ValueError) as exc:
        raise StoreError(f"value is not JSON-serialisable: {exc}",
                         hint="pass dicts, lists, str, int, float, bool or None") from exc


# what json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=...) encodes with
# (the defaults in use: none, and str for the step digests)
_CANONICAL = {(a, d): json.JSONEncoder(sort_keys=True, separators=(",", ":"), ensure_ascii=a, default=d)
              for a in (False, True) for d in (None, str)}


def round_trips(obj: Any) -> bool:
    """True when the canonical JSON of ``obj`` decodes to a value with the same canonical JSON:
    every dict key is a str (an int key comes back a str, then sorts as text). Containers
    other than dict, list and tuple, and scalars other than str, int, float, bool and None,
    answer False (undecided: digest the decoded value instead)."""
    stack = [obj]
    while stack:
        o = stack.pop()
        t = type(o)
        if t is dict:
            if not all(type(k) is str for k in o):
                return False
            values = o.values()
        elif t is list or t is tuple:
            values = o
        else:
            return False
        if _SCALARS.issuperset(map(type, values)):  # the common case (rows of floats), at C speed
            continue
        stack.extend(v for v in values if not (v is None or isinstance(v, (str, int, float))))
    return True


_SCALARS = frozenset((str, int, float, bool, type(None)))


def digest(obj: Any) -> str:
    """SHA-256 hex of the canonical JSON of ``obj``."""
    return hashlib.sha256(canonical_json(obj).encode("utf-8")).hexdigest()


def float_key(v: float | None) -> str | None:
    """A float as its exact hex form (keeps -0.0 and every bit), for digests."""
    return None if v is None else float(v).hex()


def entry_hash(prev_hash: str, seq: int, created_at: str, actor: str, action: str,
               detail: dict) -> str:
    """The hash of one entry (see module docstring)."""
    return digest([prev_hash, seq, created_at, actor, action, detail])


def check_chain(entries: list[AuditEntry]) -> list[str]:
    """Recompute the chain; return one message per broken link ([] when intact)."""
    problems: list[str] = []
    prev = GENESIS
    for expected_seq, e in enumerate(entries, start=1):
        if e.seq != expected_seq:
            problems.append(f"audit: entry {e.seq} found where {expected_seq} was expected "
                            "(entry missing or inserted)")
        if e.prev_hash != prev:
            problems.append(f"audit: entry {e.seq} does not link to the previous entry")
        if entry_hash(e.prev_hash, e.seq, e.created_at, e.actor, e.action, e.detail) != e.hash:
            problems.append(f"audit: entry {e.seq} ({e.action}) was altered: hash mismatch")
        prev = e.hash
    return problems


def cross_check(kind: str, records: dict[Any, tuple[dict, str | None]],
                entries: list[AuditEntry], action: str, id_key: str,
                legacy: tuple[str, ...] = ()) -> list[str]:
    """Every record must match the audit entry that created it, every column of it.

    records : id -> (the detail recomputed from the row now, the row's actor or None).
              The actor is compared with the entry's own (hash-chained) actor.
    legacy  : time keys older versions of fieldcal left out of the detail; for such an
              entry the row's time must lie between the previous entry and this one (the
              row was written in the same transaction, just before its entry).
    """
    logged: dict[Any, AuditEntry] = {}
    by_seq = {e.seq: e for e in entries}
    problems = []
    for e in entries:
        if e.action == action and e.detail.get(id_key) is not None:
            if e.detail[id_key] in logged:
                problems.append(f"{kind} {e.detail[id_key]}: recorded twice in the audit trail")
            logged[e.detail[id_key]] = e
    for rid, (detail, actor) in records.items():
        e = logged.get(rid)
        if e is None:
            problems.append(f"{kind} {rid}: no audit entry records it")
            continue
        want = detail
        for k in legacy:
            if k in detail and k not in e.detail:
                want = {x: v for x, v in want.items() if x != k}
                prev = by_seq.get(e.seq - 1)
                t = str(detail[k])
                if t > e.created_at or (prev is not None and t < prev.created_at):
                    problems.append(f"{kind} {rid}: {k} {t} lies outside the time of its "
                                    "audit entry (altered)")
        if canonical_json(e.detail) != canonical_json(want):  # NaN-safe comparison
            problems.append(f"{kind} {rid}: content differs from its audit entry (altered)")
        if actor is not None and actor != e.actor:
            problems.append(f"{kind} {rid}: actor {actor!r} differs from its audit entry's "
                            f"{e.actor!r} (altered)")
    for rid in logged.keys() - records.keys():
        problems.append(f"{kind} {rid}: in the audit trail but missing from the store")
    return problems
