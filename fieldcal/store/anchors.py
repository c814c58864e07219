"""Anchors of the audit chain outside the store file (docs/records.md).

The chain inside ``fieldcal.db`` shows any edit of an entry, but not the loss of its newest
entries: a copy of the file cut after entry N is a valid chain of N entries. Two files
beside the store remember how far the chain went:

- ``fieldcal.db.head``: ``{"format": "fieldcal-head/v1", "seq": N, "hash": H, "at": T}``,
  rewritten (temp file renamed over it) after every commit that appended an audit entry. It
  only moves forward, and never away from a head the store no longer holds (that evidence
  is kept for ``campaign verify``).
- ``fieldcal.db.checkpoints``: one JSON object per line, an audit head signed with the
  operator's Ed25519 key (written by fieldcal/report/checkpoints.py; the store only checks
  that the head each line names is in the chain, the signatures are checked there).

Either file can be deleted by whoever can delete the store; what that leaves detectable
is in docs/records.md.
"""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

HEAD_FORMAT = "fieldcal-head/v1"
MAX_ANCHOR_BYTES = 64 * 1024 * 1024  # a checkpoint line is ~500 bytes


@dataclass(frozen=True)
class Head:
    seq: int
    hash: str
    at: str


def head_path(db: Path) -> Path:
    return db.with_name(db.name + ".head")


def checkpoints_path(db: Path) -> Path:
    return db.with_name(db.name + ".checkpoints")


@contextmanager
def file_lock(path, refuse=None) -> Iterator[None]:
    """Exclusive lock (POSIX flock on the file ``path``, made if missing) held for the block;
    a no-op where there is no flock. When the lock file cannot be opened: the exception
    ``refuse(OSError)`` if given, else the OSError."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - non-POSIX
        yield
        return
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        if refuse is None:
            raise
        raise refuse(exc) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


@contextmanager
def locked(db: Path) -> Iterator[None]:
    """Exclusive lock serialising the anchor writers of one store."""
    with file_lock(db.with_name(db.name + ".anchor.lock")):
        yield


def read_head(db: Path) -> Head | None:
    """The head file's record, None when there is none; ValueError when it is unreadable."""
    p = head_path(db)
    try:
        size = p.stat().st_size
        if size == 0:
            return None  # a power loss right after a rename can leave it empty (write_head)
        if size > 4096:
            raise ValueError("the head file is larger than a head record")
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError, RecursionError) as exc:
        raise ValueError(f"the head file {p.name} is unreadable ({str(exc)[:80]})") from None
    if not isinstance(doc, dict) or doc.get("format") != HEAD_FORMAT or \
            not isinstance(doc.get("seq"), int) or isinstance(doc.get("seq"), bool) or \
            not isinstance(doc.get("hash"), str) or not isinstance(doc.get("at"), str):
        raise ValueError(f"the head file {p.name} is not a {HEAD_FORMAT} record")
    return Head(doc["seq"], doc["hash"], doc["at"])


def write_head(db: Path, head: Head) -> None:
    """Replace the head file atomically (temp file renamed over it). Not fsynced: a kill
    loses nothing written, and after a power loss an older head (harmless) or an empty file
    (read as no head) may be left; the store's own commits are what is synced."""
    p = head_path(db)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    data = json.dumps({"format": HEAD_FORMAT, "seq": head.seq, "hash": head.hash,
                       "at": head.at}).encode() + b"\n"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            os.write(fd, data)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()


def read_checkpoints(db: Path) -> tuple[list[tuple[int, dict]], list[str]]:
    """(line number, record) of every checkpoint line, and the problems of unreadable lines."""
    p = checkpoints_path(db)
    try:
        if p.stat().st_size > MAX_ANCHOR_BYTES:
            return [], [f"checkpoints: {p.name} is larger than {MAX_ANCHOR_BYTES} bytes"]
        text = p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        return [], []
    except (OSError, UnicodeDecodeError) as exc:
        return [], [f"checkpoints: {p.name} is unreadable ({exc})"]
    out, problems = [], []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or not isinstance(rec.get("statement"), dict):
                raise ValueError("not a checkpoint record")
            st = rec["statement"]
            if not isinstance(st.get("seq"), int) or not isinstance(st.get("head"), str):
                raise ValueError("no seq and head")
        except (ValueError, RecursionError) as exc:
            problems.append(f"checkpoints: {p.name}:{n}: unreadable line ({str(exc)[:80]})")
            continue
        out.append((n, rec))
    return out, problems


def lost_history(db: Path) -> str | None:
    """Why a store file that is missing or empty means lost history (None when it does not):
    fieldcal creates a store complete (temp file renamed in), so an empty ``fieldcal.db``,
    or one gone while its -wal file or anchors remain, was not left by fieldcal."""
    if db.exists():
        if db.is_file() and db.stat().st_size == 0:
            return ("the store file is empty (0 bytes): the campaign's history is lost "
                    "(fieldcal never leaves an empty store)")
        return None
    for other, what in ((Path(f"{db}-wal"), "its -wal file"), (head_path(db), "its head file"),
                        (checkpoints_path(db), "its signed checkpoints")):
        if other.exists():
            return f"the store file is missing but {what} ({other.name}) is there: the " \
                   "campaign's history is lost"
    return None


def problems(db: Path, has_entry) -> list[str]:
    """The anchors' heads that the chain does not hold (``has_entry(seq, hash) -> bool``)."""
    out = []
    try:
        h = read_head(db)
    except ValueError as exc:
        out.append(f"head file: {exc}")
        h = None
    if h is not None and not has_entry(h.seq, h.hash):
        out.append(f"head file: it records audit entry {h.seq} ({h.hash[:16]}..., {h.at}) "
                   "which the store does not hold: newer records were removed or the store "
                   "was replaced by an older or rewritten copy (restored on purpose: fieldcal "
                   "campaign accept-history)")
    recs, bad = read_checkpoints(db)
    out += bad
    for n, rec in recs:
        st = rec["statement"]
        if not has_entry(st["seq"], st["head"]):
            out.append(f"checkpoints: line {n} (signed by {st.get('key_id', '?')} at "
                       f"{st.get('at', '?')}) names audit entry {st['seq']} "
                       f"({str(st['head'])[:16]}...) which the store does not hold: history "
                       "was removed or rewritten")
    return out


def retire(db: Path, keep_checkpoint, stamp: str) -> list[str]:
    """Move the head file and the checkpoints aside (``<name>.retired-<stamp>``, kept, never
    deleted) after a restore accepted on purpose; checkpoint lines whose head the store still
    holds (``keep_checkpoint(record) -> bool``) stay in force. Returns the files retired."""
    out = []
    tag = stamp.replace(":", "").replace("-", "")
    h = head_path(db)
    if h.exists():
        dest = h.with_name(f"{h.name}.retired-{tag}")
        os.replace(h, dest)
        out.append(dest.name)
    cp = checkpoints_path(db)
    if cp.exists():
        recs, _ = read_checkpoints(db)
        kept = [json.dumps(rec, sort_keys=True, ensure_ascii=False) for _, rec in recs
                if keep_checkpoint(rec)]
        dest = cp.with_name(f"{cp.name}.retired-{tag}")
        os.replace(cp, dest)
        out.append(dest.name)
        if kept:
            tmp = cp.with_name(f".{cp.name}.{os.getpid()}.tmp")
            tmp.write_text("".join(line + "\n" for line in kept), encoding="utf-8")
            os.replace(tmp, cp)
    return out
