"""What a network adjustment is given: stations, shots, distances, datum (docs/network.md).

All lengths mm, angles rad, in the station frame for shots and in the network (datum) frame
for nominal coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from fieldcal.core.network.model import SIX_DOF, StationSpec
from fieldcal.errors import GeometryError, InputError

DATUM_KINDS = ("free", "fixed", "weighted", "station")


class ObservationSet:
    """Observations as parallel columns, one entry per observation (the first column's length
    is their number), with ``where``: one source label (file:line) each for messages, or none."""

    where: list

    def __len__(self) -> int:
        return len(getattr(self, fields(self)[0].name))

    def label(self, k: int) -> str:
        """Observation k's source label, "" when the set has none."""
        return self.where[k] if self.where else ""


@dataclass
class Shots(ObservationSet):
    """n shots: station and point indices, observed (Hz, V, D) and their 3x3 covariance.

    hvd : (n, 3) rad, rad, mm;  cov : (n, 3, 3) rad^2 / rad mm / mm^2;  xyz : (n, 3) mm station frame
    where : n source labels (file:line) for messages
    """

    station: np.ndarray
    point: np.ndarray
    hvd: np.ndarray
    cov: np.ndarray
    xyz: np.ndarray
    where: list = field(default_factory=list)


@dataclass
class Distances(ObservationSet):
    """Point-to-point distances (scale bars): indices, value and sigma in mm."""

    i: np.ndarray
    j: np.ndarray
    d_mm: np.ndarray
    sigma_mm: np.ndarray
    where: list = field(default_factory=list)

    @classmethod
    def empty(cls) -> Distances:
        z = np.zeros(0)
        return cls(z.astype(int), z.astype(int), z, z, [])


@dataclass
class Datum:
    """kind free: ``points`` (names, or None = all); fixed/weighted: ``nominal`` name -> xyz (mm),
    weighted also ``nominal_cov`` name -> 3x3 mm^2; station: ``station`` (name)."""

    kind: str
    points: list | None = None
    station: str | None = None
    nominal: dict = field(default_factory=dict)
    nominal_cov: dict = field(default_factory=dict)


@dataclass
class Network:
    name: str
    point_names: list
    stations: list  # StationSpec
    shots: Shots
    distances: Distances
    datum: Datum
    context: str = ""            # where the datum is stated (for messages)

    def describe(self, what: str, index: int) -> str:
        if what == "point":
            return f"point {self.point_names[index]}"
        return f"station {self.stations[index].name}"


@dataclass
class Options:
    alpha: float = 0.05           # global test and family-wise level of the snooping (Sidak)
    power: float = 0.80           # power of the tests behind the MDB
    snoop: bool = True
    max_iterations: int = 50
    variance_components: bool = False
    max_removed_fraction: float = 0.05   # snooping stops before removing more shots than this


def rotation_defect(stations) -> int:
    """3 when no station is tied to gravity, else 1 (the rotation about the vertical)."""
    return 3 if all(s.kind == SIX_DOF for s in stations) else 1


def check_network(net: Network) -> None:
    """Refuse what the adjustment cannot use, one line each (the service adds file context)."""
    n_pts = len(net.point_names)
    if len(net.stations) == 0:
        raise InputError("the network has no stations", hint="list stations: with their exports")
    if len(set(net.point_names)) != n_pts:
        raise InputError("a point name is used twice in the network's point list")
    seen = np.zeros(n_pts, bool)
    seen[net.shots.point] = True
    if not seen.all():
        name = net.point_names[int(np.flatnonzero(~seen)[0])]
        raise GeometryError(f"point {name} is not shot from any station (only in distances or nominals)",
                            hint="a point needs Hz, V, D from at least one station")
    for k, spec in enumerate(net.stations):
        if not isinstance(spec, StationSpec):
            raise InputError("stations must be StationSpec")
        if not np.any(net.shots.station == k):
            raise GeometryError(f"station {spec.name} has no shots", hint="check its exports")
    if net.datum.kind not in DATUM_KINDS:
        raise InputError(f"unknown datum kind {net.datum.kind!r}", hint="use free, fixed, weighted or station")
    if not np.all(np.isfinite(net.shots.hvd)) or np.any(net.shots.hvd[:, 2] <= 0):
        raise GeometryError("a shot has a non-finite value or a distance <= 0")
    rho = np.hypot(net.shots.xyz[:, 0], net.shots.xyz[:, 1])
    if np.any(rho <= 1e-9 * np.maximum(net.shots.hvd[:, 2], 1.0)):
        k = int(np.flatnonzero(rho <= 1e-9 * np.maximum(net.shots.hvd[:, 2], 1.0))[0])
        raise GeometryError(f"point {net.point_names[int(net.shots.point[k])]} is straight above or below station "
                            f"{net.stations[int(net.shots.station[k])].name}: its Hz is undefined",
                            context=net.shots.label(k))
    if not np.all(np.isfinite(net.shots.cov)):
        raise InputError("a shot has a non-finite covariance")
    if len(net.distances) and np.any(net.distances.sigma_mm <= 0):
        raise InputError("a distance needs a sigma > 0 mm")
    # nominal coordinates (fixed or weighted datum) carry the scale; free and station datums do not
    if all(s.range_scale for s in net.stations) and len(net.distances) == 0 \
            and net.datum.kind in ("free", "station"):
        raise GeometryError("every station estimates its range scale and no distance is given: the network "
                            "scale is not determined", hint="add a scale bar (distances:) or drop range_scale "
                                                            "from one station")
