"""Named point sets: the common currency between importers, fits and the store.

A :class:`PointSet` is an ordered list of unique point names with their coordinates,
``xyz : (N, 3) float, mm`` in one frame, and optional per-point standard uncertainties.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fieldcal.errors import InputError


@dataclass(frozen=True)
class PointSet:
    """Points in one frame.

    names : tuple of N unique point names (data, never formulas)
    xyz   : (N, 3) float, mm
    sigma : (N, 3) float, mm, standard uncertainty per axis, or None
    frame : name of the frame the coordinates are in (free text)
    """

    names: tuple[str, ...]
    xyz: np.ndarray
    sigma: np.ndarray | None = None
    frame: str = ""
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        xyz = np.asarray(self.xyz, dtype=float).reshape(-1, 3)
        if len(self.names) != len(xyz):
            raise InputError(f"{len(self.names)} names for {len(xyz)} coordinate rows", context=self.source)
        seen: dict[str, int] = {}
        dups = []
        for name in self.names:
            if name in seen:
                dups.append(name)
            seen[name] = 1
        if dups:
            raise InputError(
                f"duplicate point names: {', '.join(sorted(set(dups)))}",
                context=self.source,
                hint="each point may appear once in a point set; rounds belong in separate sets",
            )
        xyz.setflags(write=False)
        object.__setattr__(self, "xyz", xyz)
        object.__setattr__(self, "names", tuple(self.names))
        if self.sigma is not None:
            sig = np.asarray(self.sigma, dtype=float).reshape(-1, 3)
            sig.setflags(write=False)
            object.__setattr__(self, "sigma", sig)

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def get(self, name: str) -> np.ndarray:
        """Coordinates of one point, (3,) mm."""
        try:
            return self.xyz[self.names.index(name)]
        except ValueError:
            raise InputError(f"no point named {name!r}", context=self.source) from None

    def subset(self, names) -> PointSet:
        """The points named, in that order; missing names are an error listing all of them."""
        names = list(names)
        missing = [n for n in names if n not in self.names]
        if missing:
            raise InputError(f"points not found: {', '.join(missing)}", context=self.source)
        idx = [self.names.index(n) for n in names]
        sig = None if self.sigma is None else self.sigma[idx]
        return PointSet(tuple(names), self.xyz[idx], sig, self.frame, self.source)

    def as_dict(self) -> dict[str, list[float]]:
        return {n: [float(v) for v in p] for n, p in zip(self.names, self.xyz)}

    @classmethod
    def from_dict(cls, points: dict, frame: str = "", source: str = "") -> PointSet:
        names = tuple(points)
        xyz = np.array([points[n] for n in names], dtype=float).reshape(-1, 3)
        return cls(names, xyz, None, frame, source)


def match(a: PointSet, b: PointSet) -> tuple[list[str], list[str], list[str]]:
    """Names common to both sets (in the order of ``a``), only in ``a``, only in ``b``."""
    common = [n for n in a.names if n in b.names]
    only_a = [n for n in a.names if n not in b.names]
    only_b = [n for n in b.names if n not in a.names]
    return common, only_a, only_b
