"""Loading the QA keyring (format in keys.py): every problem names the file and line."""

from __future__ import annotations

import base64
import binascii
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from fieldcal import yamlfile
from fieldcal.errors import InputError, RecipeError, SignatureError
from fieldcal.report.keys import ID_RE, KEY_ID_RE, KeyInfo, key_id_of, parse_meanings, parse_time

FIELDS = ("id", "name", "key_id", "public_key", "meanings", "valid_from", "valid_until",
          "revoked_at", "revoked_reason")


@dataclass(frozen=True)
class TrustedKey:
    info: KeyInfo
    valid_from: datetime | None
    valid_until: datetime | None
    revoked_at: datetime | None


@dataclass(frozen=True)
class Keyring:
    path: str
    keys: dict[str, TrustedKey]  # key_id -> entry


def load_keyring(path) -> Keyring:
    p = Path(path)
    try:
        data, lines = yamlfile.load(p)
    except RecipeError as exc:
        raise SignatureError(f"keyring: {exc.message}", context=exc.context) from None

    def where(*loc) -> str:
        line = yamlfile.line_of(lines, loc)
        return f"{p}:{line}" if line else str(p)

    if not isinstance(data, dict) or data.get("keyring") != 1 or not isinstance(data.get("keys"), list):
        raise SignatureError("not a fieldcal keyring (expected 'keyring: 1' and a list 'keys')",
                             context=where())
    out: dict[str, TrustedKey] = {}
    for i, e in enumerate(data["keys"]):
        w = where("keys", i)
        if not isinstance(e, dict):
            raise SignatureError("a keyring entry must be a mapping", context=w)
        unknown = [k for k in e if k not in FIELDS]
        if unknown:
            raise SignatureError(f"unknown key {unknown[0]!r} (expected {', '.join(FIELDS)})",
                                 context=where("keys", i, unknown[0]))
        for k in ("id", "name", "key_id", "public_key", "meanings"):
            if e.get(k) in (None, ""):
                raise SignatureError(f"keyring entry {i + 1} has no {k!r}", context=w)
        if not isinstance(e["id"], str) or not ID_RE.match(e["id"]):
            raise SignatureError(f"bad key name {str(e['id'])[:60]!r}", context=where("keys", i, "id"))
        for k, ok, expected in (
                ("name", isinstance(e["name"], str) and 0 < len(e["name"].strip()) <= 200,
                 "the printed name (text, up to 200 characters)"),
                ("key_id", isinstance(e["key_id"], str) and bool(KEY_ID_RE.match(e["key_id"])),
                 "16 lower-case hex digits"),
                ("public_key", isinstance(e["public_key"], str), "base64 text"),
                ("revoked_reason", e.get("revoked_reason") is None or isinstance(e["revoked_reason"], str),
                 "text or null")):
            if not ok:
                raise SignatureError(f"{k}: expected {expected}, got {str(e.get(k))[:60]!r}",
                                     context=where("keys", i, k))
        try:
            pub = base64.b64decode(str(e["public_key"]), validate=True)
        except (binascii.Error, ValueError):
            pub = b""
        if len(pub) != 32:
            raise SignatureError("public_key must be the base64 of a raw 32-byte Ed25519 key",
                                 context=where("keys", i, "public_key"))
        if key_id_of(pub) != str(e["key_id"]):
            raise SignatureError(f"key_id {e['key_id']} does not match its public_key "
                                 f"(that is {key_id_of(pub)})", context=where("keys", i, "key_id"))
        try:
            meanings = parse_meanings(e["meanings"] if isinstance(e["meanings"], (list, str)) else "")
        except InputError as exc:
            raise SignatureError(exc.message, context=where("keys", i, "meanings")) from None
        times = {k: parse_time(e.get(k), where("keys", i, k))
                 for k in ("valid_from", "valid_until", "revoked_at")}
        if e["key_id"] in out:
            raise SignatureError(f"key {e['key_id']} is listed twice", context=w)
        info = KeyInfo(e["id"], str(e["name"]), e["key_id"], pub, meanings,
                       _iso(times["valid_from"]), _iso(times["valid_until"]),
                       _iso(times["revoked_at"]),
                       None if e.get("revoked_reason") is None else str(e["revoked_reason"]),
                       str(p))
        out[e["key_id"]] = TrustedKey(info, times["valid_from"], times["valid_until"],
                                      times["revoked_at"])
    return Keyring(str(p), out)


def _iso(dt: datetime | None) -> str | None:
    return None if dt is None else dt.strftime("%Y-%m-%dT%H:%M:%S.%fZ").replace(".000000Z", "Z")
