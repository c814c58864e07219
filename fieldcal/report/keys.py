"""Signing keys (one per person) and the QA keyring of trusted public keys.

A key is an Ed25519 pair kept in ``<config>/fieldcal/keys/<ID>.key.json`` (mode 0600, folder
0700; <config> is $XDG_CONFIG_HOME or ~/.config), the private key as an encrypted PKCS#8 PEM
(passphrase asked at each signing). Key id = the first 16 hex digits of the SHA-256 of the
raw 32-byte public key. Names (``--id``) are never reused: a person's next key is a new name.

The keyring is YAML that QA maintains (``fieldcal keys export ID...`` starts one)::

    keyring: 1
    keys:
      - id: jqi
        name: Jane Q. Inspector
        key_id: 3f2a...                 # must match public_key
        public_key: <base64 of the raw 32 bytes>
        meanings: [prepared, reviewed]
        valid_from: "2024-05-01T00:00:00Z"
        valid_until: null               # UTC ISO-8601 or null
        revoked_at: null
        revoked_reason: null

Retired and revoked keys stay in the keyring so old reports still verify.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import os
import re
from dataclasses import astuple, dataclass, field
from datetime import UTC, date, datetime
from pathlib import Path

from fieldcal import yamlfile
from fieldcal.errors import InputError, SignatureError
from fieldcal.fileio import read_input
from fieldcal.store.audit import utc_now

MEANINGS = ("prepared", "reviewed", "approved")
KEY_FORMAT = "fieldcal-key/v1"
ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


@dataclass(frozen=True)
class KeyInfo:
    """A person's public key as in a key file or a keyring entry."""

    id: str
    name: str
    key_id: str
    public_key: bytes
    meanings: tuple[str, ...]
    valid_from: str | None = None
    valid_until: str | None = None
    revoked_at: str | None = None
    revoked_reason: str | None = None
    path: str = ""


@dataclass(frozen=True)
class Signer(KeyInfo):
    """A person's key (as in the key file) with its private key unsealed: what signs."""

    private_key: object = field(kw_only=True, repr=False, compare=False)  # Ed25519PrivateKey


def key_id_of(public_raw: bytes) -> str:
    return hashlib.sha256(public_raw).hexdigest()[:16]


def key_folder(explicit=None) -> Path:
    if explicit is not None:
        return Path(explicit)
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "fieldcal" / "keys"


def parse_meanings(text) -> tuple[str, ...]:
    if not isinstance(text, (str, list, tuple)) or \
            (not isinstance(text, str) and not all(isinstance(m, str) for m in text)):
        raise InputError(f"meanings must be a list of {', '.join(MEANINGS)}, got {text!r}"[:200])
    items = [m.strip() for m in (text.split(",") if isinstance(text, str) else text) if m.strip()]
    bad = [m for m in items if m not in MEANINGS]
    if bad or not items:
        raise InputError(f"meanings must be among {', '.join(MEANINGS)}, got {text!r}")
    return tuple(dict.fromkeys(items))


def check_meaning(allowed, meaning, key_id: str) -> None:
    if meaning not in MEANINGS:
        raise InputError(f"meaning must be one of {', '.join(MEANINGS)}, got {meaning!r}")
    if meaning not in allowed:
        raise SignatureError(f"key {key_id} may not sign as {meaning!r} (allowed: "
                             f"{', '.join(allowed)})")


MIN_PASSPHRASE = 12  # characters; a new key's passphrase guards every signature made with it


def check_new_passphrase(passphrase: str) -> None:
    """A new key's passphrase: at least MIN_PASSPHRASE characters (``fieldcal keys new``)."""
    if len(passphrase or "") < MIN_PASSPHRASE:
        raise InputError(f"the passphrase has {len(passphrase or '')} characters: a new key needs at least "
                         f"{MIN_PASSPHRASE}", hint="a few unrelated words make a long passphrase that is easy "
                                                   "to type")


def new_key(id: str, name: str, passphrase: str, meanings=MEANINGS, key_dir=None) -> KeyInfo:
    """Make an Ed25519 pair; the private key sealed with ``passphrase`` (scrypt + ChaCha20-Poly1305);
    the key file is created 0600."""
    from cryptography.hazmat.primitives import serialization as ser
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey


    if not isinstance(id, str) or not ID_RE.match(id):
        raise InputError(f"key name {id!r}: use letters, digits, '.', '_' or '-' (up to 64)")
    if not name or not name.strip():
        raise InputError("a key needs the printed name of its person (--name)")
    if not passphrase:
        raise InputError("a key needs a non-empty passphrase")
    meanings = parse_meanings(meanings)
    folder = key_folder(key_dir)
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    path = folder / f"{id}.key.json"
    if path.exists():
        raise InputError(f"a key named {id!r} exists already", context=str(path),
                         hint="key names are never reused: choose a new --id (e.g. "
                              f"{id}-2) and retire the old key in the keyring")
    priv = Ed25519PrivateKey.generate()
    pub = priv.public_key().public_bytes(ser.Encoding.Raw, ser.PublicFormat.Raw)
    raw = priv.private_bytes(ser.Encoding.Raw, ser.PrivateFormat.Raw, ser.NoEncryption())
    created = utc_now(whole_seconds=True)  # like signed_at
    doc = {"format": KEY_FORMAT, "id": id, "name": name.strip(), "key_id": key_id_of(pub),
           "public_key": base64.b64encode(pub).decode(), "meanings": list(meanings),
           "created_at": created, "private_key": seal(raw, passphrase, key_id_of(pub))}
    fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
        fh.flush()
        os.fsync(fh.fileno())
    os.chmod(path, 0o600)
    return _info(doc, str(path))


def _info(doc: dict, path: str) -> KeyInfo:
    pub = base64.b64decode(doc["public_key"])
    return KeyInfo(doc["id"], doc["name"], doc["key_id"], pub, tuple(doc["meanings"]),
                   valid_from=doc.get("created_at"), path=path)


def read_json(path, max_bytes: int, unreadable: str, not_json: str):
    """The JSON value of the small file ``path``; a SignatureError ``"{unreadable}: why"`` when
    it cannot be read (fileio.read_input's refusals), ``"{not_json}: why"`` when it is not JSON."""
    try:
        return json.loads(read_input(path, max_bytes).decode("utf-8"))
    except InputError as exc:
        raise SignatureError(f"{unreadable}: {exc.message}", context=str(path)) from None
    except (ValueError, RecursionError) as exc:  # bad UTF-8, bad JSON, a 5,000-digit number
        raise SignatureError(f"{not_json}: {str(exc)[:120]}", context=str(path)) from None


def _read_key_file(path: Path) -> dict:
    doc = read_json(path, MAX_KEY_FILE_BYTES, "cannot read the key file", "cannot read the key file")
    need = ("format", "id", "name", "key_id", "public_key", "meanings", "private_key")
    if not isinstance(doc, dict) or doc.get("format") != KEY_FORMAT or any(k not in doc for k in need):
        raise SignatureError(f"not a fieldcal key file (expected {KEY_FORMAT} with "
                             f"{', '.join(need)})", context=str(path))
    check_key_fields(doc, str(path))
    return doc


MAX_KEY_FILE_BYTES = 64 * 1024
KEY_ID_RE = re.compile(r"^[0-9a-f]{16}$")
# scrypt bounds: n a power of two from 2^10 to 2^20, r 1..16, p 1..4, memory 128*n*r <= 1 GiB
# (fieldcal writes n = 2^15, r = 8, p = 1: 32 MiB); beyond them a key file is refused unread.
SCRYPT_N = (2**10, 2**20)
SCRYPT_R = (1, 16)
SCRYPT_P = (1, 4)
SCRYPT_MAX_BYTES = 1 << 30


# Legacy (PKCS#8 PBES2) keys: the PBKDF2 iteration count bounded like scrypt's parameters, so a
# key file cannot make an unlock run for hours (docs/records.md). cryptography wrote 2048.
PBKDF2_ROUNDS = (1000, 1_000_000)
_OID_PBES2 = bytes.fromhex("2a864886f70d01050d")   # 1.2.840.113549.1.5.13
_OID_PBKDF2 = bytes.fromhex("2a864886f70d01050c")  # 1.2.840.113549.1.5.12


def _der(buf: bytes, at: int, tag: int) -> tuple[bytes, int]:
    """The body of the DER element with ``tag`` at ``at`` and the offset after it (ValueError if not)."""
    if at + 2 > len(buf) or buf[at] != tag:
        raise ValueError("unexpected DER element")
    n, at = buf[at + 1], at + 2
    if n & 0x80:
        k = n & 0x7F
        if not 1 <= k <= 3 or at + k > len(buf):
            raise ValueError("bad DER length")
        n, at = int.from_bytes(buf[at:at + k], "big"), at + k
    if at + n > len(buf):
        raise ValueError("truncated DER")
    return buf[at:at + n], at + n


def pkcs8_pbkdf2_rounds(pem: str) -> int | None:
    """The PBKDF2 iteration count of an encrypted PKCS#8 PEM (PBES2), None for any other form."""
    lines = pem.strip().splitlines()
    if len(lines) < 3 or lines[0] != "-----BEGIN ENCRYPTED PRIVATE KEY-----" \
            or lines[-1] != "-----END ENCRYPTED PRIVATE KEY-----":
        return None
    try:
        der = base64.b64decode("".join(lines[1:-1]), validate=True)
        info, _ = _der(der, 0, 0x30)                  # EncryptedPrivateKeyInfo
        alg, _ = _der(info, 0, 0x30)                  # encryptionAlgorithm
        oid, at = _der(alg, 0, 0x06)
        if oid != _OID_PBES2:
            return None
        params, _ = _der(alg, at, 0x30)               # PBES2-params
        kdf, _ = _der(params, 0, 0x30)                # keyDerivationFunc
        oid, at = _der(kdf, 0, 0x06)
        if oid != _OID_PBKDF2:
            return None
        pbkdf2, _ = _der(kdf, at, 0x30)               # PBKDF2-params: salt, iterationCount, ...
        _, at = _der(pbkdf2, 0, 0x04)
        count, _ = _der(pbkdf2, at, 0x02)
    except (ValueError, binascii.Error):
        return None
    if not 1 <= len(count) <= 8:
        return None
    return int.from_bytes(count, "big", signed=True)


def _field(doc: dict, key: str, where: str, ok: bool, expected: str) -> None:
    if not ok:
        raise SignatureError(f"key file field {key!r}: expected {expected}, got "
                             f"{str(doc.get(key))[:60]!r}", context=where,
                             hint="the key file was damaged or edited; use another key")


def _b64(v, n: int | tuple[int, int]) -> bytes | None:
    if not isinstance(v, str) or len(v) > 4096:
        return None
    try:
        b = base64.b64decode(v, validate=True)
    except (binascii.Error, ValueError):
        return None
    lo, hi = (n, n) if isinstance(n, int) else n
    return b if lo <= len(b) <= hi else None


def check_key_fields(doc: dict, where: str) -> None:
    """Every field of a key file, with the scrypt parameters bounded (exit 2 naming it)."""
    _field(doc, "id", where, isinstance(doc["id"], str) and bool(ID_RE.match(doc["id"])),
           "a key name (letters, digits, '.', '_', '-')")
    _field(doc, "name", where, isinstance(doc["name"], str) and 0 < len(doc["name"].strip()) <= 200,
           "the printed name (text, up to 200 characters)")
    _field(doc, "key_id", where, isinstance(doc["key_id"], str) and bool(KEY_ID_RE.match(doc["key_id"])),
           "16 lower-case hex digits")
    pub = _b64(doc["public_key"], 32)
    _field(doc, "public_key", where, pub is not None, "the base64 of a raw 32-byte Ed25519 key")
    _field(doc, "key_id", where, key_id_of(pub) == doc["key_id"], f"{key_id_of(pub)} (of its public_key)")
    try:
        parse_meanings(doc["meanings"])
    except InputError:
        _field(doc, "meanings", where, False, f"a list among {', '.join(MEANINGS)}")
    if doc.get("created_at") is not None:
        _field(doc, "created_at", where, isinstance(doc["created_at"], str) and _is_time(doc["created_at"]),
               "a UTC ISO-8601 time")
    sealed = doc["private_key"]
    if isinstance(sealed, str):
        _field(doc, "private_key", where, len(sealed) < 8192 and sealed.startswith("-----BEGIN"),
               "a sealed key or an encrypted PEM")
        rounds = pkcs8_pbkdf2_rounds(sealed)
        _field(doc, "private_key", where, rounds is not None and PBKDF2_ROUNDS[0] <= rounds <= PBKDF2_ROUNDS[1],
               f"an encrypted PKCS#8 PEM (PBES2, PBKDF2 with {PBKDF2_ROUNDS[0]} to {PBKDF2_ROUNDS[1]} "
               f"iterations{'' if rounds is None else f', not {rounds}'})")
        return
    _field(doc, "private_key", where, isinstance(sealed, dict), "a sealed key (a mapping)")
    _field(sealed, "kdf", where, sealed.get("kdf") == "scrypt", "'scrypt'")
    _field(sealed, "cipher", where, sealed.get("cipher") == "chacha20-poly1305", "'chacha20-poly1305'")
    n, r, p = (sealed.get(k) for k in ("n", "r", "p"))
    ints = all(isinstance(x, int) and not isinstance(x, bool) for x in (n, r, p))
    _field(sealed, "n", where, ints and SCRYPT_N[0] <= n <= SCRYPT_N[1] and n & (n - 1) == 0,
           f"a power of two from {SCRYPT_N[0]} to {SCRYPT_N[1]}")
    _field(sealed, "r", where, SCRYPT_R[0] <= r <= SCRYPT_R[1], f"{SCRYPT_R[0]} to {SCRYPT_R[1]}")
    _field(sealed, "p", where, SCRYPT_P[0] <= p <= SCRYPT_P[1], f"{SCRYPT_P[0]} to {SCRYPT_P[1]}")
    _field(sealed, "n", where, 128 * n * r <= SCRYPT_MAX_BYTES, f"128*n*r within {SCRYPT_MAX_BYTES} bytes")
    _field(sealed, "salt", where, _b64(sealed.get("salt"), (16, 64)) is not None, "16 to 64 base64 bytes")
    _field(sealed, "nonce", where, _b64(sealed.get("nonce"), 12) is not None, "12 base64 bytes")
    _field(sealed, "ciphertext", where, _b64(sealed.get("ciphertext"), 48) is not None,
           "48 base64 bytes (the sealed 32-byte key and its tag)")


def _is_time(v: str) -> bool:
    try:
        parse_time(v, "")
    except SignatureError:
        return False
    return True


def list_keys(key_dir=None) -> list[KeyInfo]:
    folder = key_folder(key_dir)
    if not folder.is_dir():
        return []
    return [_info(_read_key_file(p), str(p)) for p in sorted(folder.glob("*.key.json"))]


def find_key(ref: str, key_dir=None) -> tuple[KeyInfo, dict]:
    """A key by name (``jqi``) or key id (16 hex digits)."""
    folder = key_folder(key_dir)
    path = folder / f"{ref}.key.json"
    if ID_RE.match(ref or "") and path.is_file():
        doc = _read_key_file(path)
        return _info(doc, str(path)), doc
    for p in sorted(folder.glob("*.key.json")) if folder.is_dir() else []:
        doc = _read_key_file(p)
        if doc["key_id"] == ref:
            return _info(doc, str(p)), doc
    raise SignatureError(f"no key {ref!r} in {folder}",
                         hint="fieldcal keys list shows the keys; --key-dir points elsewhere")


SCRYPT = {"n": 2**15, "r": 8, "p": 1}  # about 32 MiB and 0.1 s per unlock: slow to brute-force


def seal(raw_private: bytes, passphrase: str, key_id: str) -> dict:
    """The 32-byte Ed25519 private key encrypted under a scrypt-derived key (ChaCha20-Poly1305,
    the key id as associated data, so a sealed key cannot be moved to another key file)."""
    from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
    from cryptography.hazmat.primitives.kdf.scrypt import Scrypt

    salt, nonce = os.urandom(16), os.urandom(12)
    k = Scrypt(salt=salt, length=32, **SCRYPT).derive(passphrase.encode("utf-8"))
    ct = ChaCha20Poly1305(k).encrypt(nonce, raw_private, key_id.encode("ascii"))
    b64 = lambda b: base64.b64encode(b).decode()  # noqa: E731
    return {"kdf": "scrypt", **SCRYPT, "salt": b64(salt), "cipher": "chacha20-poly1305",
            "nonce": b64(nonce), "ciphertext": b64(ct)}


def _unseal(sealed, passphrase: str, key_id: str, where: str):
    """The private key object from a sealed dict (or a legacy encrypted PKCS#8 PEM)."""
    from cryptography.exceptions import InvalidTag
    from cryptography.hazmat.primitives import serialization as ser
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
    from cryptography.hazmat.primitives.kdf.scrypt import Scrypt

    pw = (passphrase or "").encode("utf-8")
    if isinstance(sealed, str):  # keys written before scrypt sealing: PKCS#8 PBES2
        try:
            return ser.load_pem_private_key(sealed.encode("ascii"), password=pw)
        except (ValueError, TypeError):
            raise
        except Exception as exc:  # noqa: BLE001 - UnsupportedAlgorithm and backend errors
            raise SignatureError(f"the key file's private key cannot be loaded ({type(exc).__name__})",
                                 context=where) from None
    try:
        if sealed.get("kdf") != "scrypt" or sealed.get("cipher") != "chacha20-poly1305":
            raise SignatureError("unknown private key protection", context=where)
        k = Scrypt(salt=base64.b64decode(sealed["salt"]), length=32, n=int(sealed["n"]), r=int(sealed["r"]),
                   p=int(sealed["p"])).derive(pw)
        raw = ChaCha20Poly1305(k).decrypt(base64.b64decode(sealed["nonce"]), base64.b64decode(sealed["ciphertext"]),
                                          key_id.encode("ascii"))
    except InvalidTag:
        raise ValueError("wrong passphrase") from None
    except SignatureError:
        raise
    except (KeyError, TypeError, ValueError, OverflowError, MemoryError) as exc:
        raise SignatureError(f"the key file's private key is damaged ({type(exc).__name__})", context=where) from None
    except BaseException as exc:  # the backend's panics are BaseExceptions: never a traceback
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            raise
        raise SignatureError(f"the key file's private key cannot be unsealed ({type(exc).__name__})",
                             context=where) from None
    return Ed25519PrivateKey.from_private_bytes(raw)


def check_private_mode(path: str) -> None:
    """Refuse a private key file that others may read or write (as ssh does)."""
    if os.name != "posix":  # pragma: no cover - no POSIX modes
        return
    try:
        mode = os.stat(path).st_mode & 0o777
    except OSError as exc:
        raise SignatureError(f"cannot read the key file: {exc}", context=path) from None
    if mode & 0o077:
        raise SignatureError(f"the private key file has mode {mode:04o}: others can read it, so "
                             "it is not used", context=path, hint=f"chmod 600 {path}")


def load_signer(ref: str, passphrase: str, key_dir=None) -> Signer:
    from cryptography.hazmat.primitives import serialization as ser

    info, doc = find_key(ref, key_dir)
    check_private_mode(info.path)
    try:
        priv = _unseal(doc["private_key"], passphrase, info.key_id, info.path)
    except (ValueError, TypeError):
        raise SignatureError(f"wrong passphrase for key {info.id} ({info.key_id}), or the key file was altered",
                             context=info.path) from None
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    if not isinstance(priv, Ed25519PrivateKey):
        raise SignatureError("the key file's private key is not an Ed25519 key", context=info.path)
    pub = priv.public_key().public_bytes(ser.Encoding.Raw, ser.PublicFormat.Raw)
    if key_id_of(pub) != info.key_id or pub != info.public_key:
        raise SignatureError("the key file's private and public keys do not match",
                             context=info.path)
    return Signer(*astuple(info), private_key=priv)


def export_keyring(infos, comment: str = "") -> str:
    """A keyring (YAML text) trusting ``infos`` from their creation on."""
    keys = [{"id": k.id, "name": k.name, "key_id": k.key_id,
             "public_key": base64.b64encode(k.public_key).decode(), "meanings": list(k.meanings),
             "valid_from": k.valid_from, "valid_until": k.valid_until,
             "revoked_at": k.revoked_at, "revoked_reason": k.revoked_reason} for k in infos]
    head = ("# fieldcal keyring: public keys trusted to sign reports (QA maintains it).\n"
            "# Times are UTC ISO-8601. Revoke with revoked_at + revoked_reason; never delete.\n")
    if comment:
        head += f"# {comment}\n"
    return head + yamlfile.dump({"keyring": 1, "keys": keys}, sort_keys=False,
                                 allow_unicode=True)


def parse_time(v, where: str) -> datetime | None:
    """A keyring time: UTC ISO-8601 text (or a YAML timestamp/date); None for null."""
    if v is None or v == "":
        return None
    if isinstance(v, datetime):
        dt = v
    elif isinstance(v, date):
        dt = datetime(v.year, v.month, v.day)
    else:
        try:
            text = str(v)
            if len(text) > 64:
                raise ValueError("too long")
            dt = datetime.fromisoformat(text.replace("Z", "+00:00"))
        except ValueError:
            raise SignatureError(f"expected a UTC ISO-8601 time such as 2024-05-01T12:00:00Z, "
                                 f"got {v!r}", context=where) from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    try:
        return dt.astimezone(UTC)
    except OverflowError:
        raise SignatureError(f"time {v!r} is out of range", context=where) from None
