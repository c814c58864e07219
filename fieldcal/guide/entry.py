"""Data entry for a measure step: what the store holds for a station, exports read and
checked before they are stored, names the step does not know, and points typed by hand.

Everything goes through the store as imports (one transaction each), so a kill at any moment
loses nothing that was acknowledged. A typed point is kept as a small synthetic raw file
("typed entry"), bit-exact like any export, with its own import row.
"""

from __future__ import annotations

import difflib
import hashlib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from fieldcal.errors import InputError
from fieldcal.io import read_export
from fieldcal.store.audit import utc_now

TYPED_FORMAT = "typed"


@dataclass
class StationState:
    """The station's current (not superseded) observations, by round."""

    points: list[str]
    needed: int
    rounds: dict[int, dict[str, list[float]]] = field(default_factory=dict)
    imports: list = field(default_factory=list)

    @property
    def complete_rounds(self) -> list[int]:
        return [k for k in sorted(self.rounds) if all(p in self.rounds[k] for p in self.points)]

    @property
    def complete(self) -> bool:
        return len(self.complete_rounds) >= self.needed and len(self.complete_rounds) == len(self.rounds)

    def columns(self) -> list[int]:
        have = sorted(self.rounds)
        nxt = (have[-1] if have else 0) + 1
        while len(have) < self.needed:
            have.append(nxt)
            nxt += 1
        return have

    def missing(self) -> dict[int, list[str]]:
        return {k: [p for p in self.points if p not in self.rounds.get(k, {})] for k in self.columns()
                if any(p not in self.rounds.get(k, {}) for p in self.points)}

    def unknown(self) -> list[str]:
        return sorted({p for r in self.rounds.values() for p in r if p not in self.points})

    def deviations(self) -> dict[tuple[str, int], float]:
        """(point, round) -> max |deviation from the mean of its rounds| over x, y, z, mm (>= 2 rounds)."""
        out = {}
        for p in self.points:
            rs = [(k, r[p]) for k, r in self.rounds.items() if p in r]
            if len(rs) < 2:
                continue
            mean = [sum(v[a] for _, v in rs) / len(rs) for a in range(3)]
            for k, v in rs:
                out[(p, k)] = max(abs(v[a] - mean[a]) for a in range(3))
        return out

    def repeatability(self) -> tuple[float, str] | None:
        dev = self.deviations()
        if not dev:
            return None
        (p, _), v = max(dev.items(), key=lambda kv: kv[1])
        return v, p

    def next_round(self) -> int:
        """The round being prompted: the first one that lacks a point (after the last when all
        are complete). A typed point and the next export go there."""
        for k in self.columns():
            if any(p not in self.rounds.get(k, {}) for p in self.points):
                return k
        return max(self.rounds, default=0) + 1

    def round_for(self, point: str) -> int:
        """The round a typed point belongs to: the round being prompted (InputError when it is
        already there: undo first to replace it)."""
        k = self.next_round()
        if point in self.rounds.get(k, {}):
            raise InputError(f"{point} is already measured in round {k}",
                             hint="undo the import that brought it to replace it")
        return k


def station_state(store, procedure: str, station: str, points: list[str], needed: int) -> StationState:
    st = StationState(list(points), int(needed))
    for o in store.observations(procedure=procedure, station=station):
        st.rounds.setdefault(o.round, {})[o.point] = [o.x, o.y, o.z]
    st.imports = store.imports(procedure=procedure, station=station)
    return st


def round_tolerance(steps: list[dict], measure_id: str) -> float | None:
    """The repeatability tolerance that applies to a measure step's rounds (check or average)."""
    tols = []
    for s in steps:
        refs = s.get("measure")
        refs = refs if isinstance(refs, list) else [refs]
        if measure_id in refs:
            v = s.get("tol") if s["kind"] == "check" else s.get("round_tol") if s["kind"] == "average" else None
            try:
                tols.append(float(v))
            except (TypeError, ValueError):
                pass
    return min(tols) if tols else None


def resolve_file(text: str, campaign_folder: Path) -> Path | None:
    p = Path(text).expanduser()
    for cand in ([p] if p.is_absolute() else [p, campaign_folder / p]):
        if cand.is_file():
            return cand
    return None


@dataclass(frozen=True)
class Preview:
    path: Path
    raw: bytes
    sha256: str
    result: object
    names: list[str]            # distinct names in file order (after rename)


def preview(path: Path, options, rename: dict) -> Preview:
    result = read_export(str(path), options)
    raw = result.raw  # the bytes the importer read, kept bit-exact by the store
    names = list(dict.fromkeys(rename.get(n, n) for n in result.names))
    return Preview(path, raw, hashlib.sha256(raw).hexdigest(), result, names)


def _norm(name: str) -> str:
    """A name without case, spaces, punctuation or leading zeros: ``ers-01`` -> ``ERS1``."""
    s = re.sub(r"[^0-9A-Za-z]", "", name).upper()
    return re.sub(r"(?<!\d)0+(?=\d)", "", s)


def _digits(name: str) -> list[str]:
    return re.findall(r"\d+", _norm(name))


def suggestions(names: list[str], points: list[str]) -> tuple[dict[str, str], str]:
    """For names the step does not know: ({name: suggested point}, how).

    By order when none of the file's names is a point of the step and it has as many names as
    the step has points (``Point 29`` -> ERS1 by order), otherwise by spelling: the same name
    but for case, spaces, punctuation or leading zeros (``ers 01`` -> ERS1), or a close spelling
    with the same numbers (``ESR1`` -> ERS1; ERS5 is never ERS4). One name to one point, never
    to a point the file already holds, never two names to one point.
    """
    unknown = [n for n in names if n not in points]
    if not unknown:
        return {}, ""
    if len(unknown) == len(names) and len(names) == len(points):
        return dict(zip(names, points)), "by order"
    present = set(names) & set(points)
    free = [p for p in points if p not in present]
    by_norm = {}
    for p in free:
        by_norm.setdefault(_norm(p), []).append(p)
    cand = {}
    for n in unknown:
        same = by_norm.get(_norm(n), [])
        if len(same) == 1:
            cand[n] = same[0]
            continue
        close = difflib.get_close_matches(_norm(n), [_norm(p) for p in free], n=2, cutoff=0.75)
        close = [c for c in close if _digits(c) == _digits(n)]
        if len(close) == 1 and len(by_norm.get(close[0], [])) == 1:
            cand[n] = by_norm[close[0]][0]
    claimed: dict[str, int] = {}
    for p in cand.values():
        claimed[p] = claimed.get(p, 0) + 1
    return {n: p for n, p in cand.items() if claimed[p] == 1}, "similar name"


def parse_typed(text: str, points: list[str]):
    """``NAME X Y Z`` (mm) -> (name, [x, y, z]); None when the text does not look like a point."""
    tokens = text.split()
    if len(tokens) < 2:
        return None
    name_known = any(" ".join(tokens[:k]) in points for k in range(1, len(tokens)))
    if len(tokens) < 4:
        if name_known:
            raise InputError("type a missed point as NAME X Y Z: three coordinates in mm")
        return None
    name = " ".join(tokens[:-3])
    xyz = []
    for t in tokens[-3:]:
        try:
            v = float(t)
        except ValueError:
            if name_known or sum(_is_number(x) for x in tokens[-3:]) >= 1:
                raise InputError(f"{t!r} is not a number: type a point as NAME X Y Z (mm)") from None
            return None
        if not math.isfinite(v):
            raise InputError(f"{t!r} is not a finite coordinate")
        xyz.append(v)
    if name not in points:
        close = difflib.get_close_matches(name, points, n=1)
        raise InputError(f"unknown point {name!r}: this step measures {', '.join(points)}"
                         + (f" (did you mean {close[0]}?)" if close else ""))
    return name, xyz


def _is_number(t: str) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False


def store_typed(store, procedure: str, station: str, round_no: int, name: str, xyz: list[float], actor: str,
                typed: str) -> int:
    """One typed point as an import of a synthetic raw "typed entry" file (provenance: typed by operator)."""

    line = f"{name},{xyz[0]!r},{xyz[1]!r},{xyz[2]!r}"
    text = (f"# fieldcal typed entry: typed by operator {actor} at {utc_now()}\n"
            f"# procedure {procedure}, station {station}, round {round_no}, units mm\n"
            f"point,x,y,z\n{line}\n")
    raw = text.encode("utf-8")
    sha = store.add_raw_file(f"typed-{procedure}-{station}-r{round_no}-{name}.csv", raw, actor=actor)
    obs = [{"point": name, "round": int(round_no), "x": xyz[0], "y": xyz[1], "z": xyz[2], "sigma": None,
            "line": 4, "column": None, "text": typed, "time": None, "comment": "typed by operator"}]
    return store.add_import(procedure, station, int(round_no), sha, TYPED_FORMAT, "mm", obs, actor=actor)
