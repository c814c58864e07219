"""Start values: closed-form rigid fits of each station onto what is already known
(docs/network.md, "Solver"), reusing the best-fit code of fieldcal.core.bestfit.

The first station placed defines the frame of a free or station datum (its own frame, levelled
when the network is tied to gravity); for a fixed or weighted datum the nominals are known
first. Each further station is fitted (4-DOF when levelled) onto at least three known points.
"""

from __future__ import annotations

import numpy as np

from fieldcal.core.bestfit import fit
from fieldcal.core.network.model import LEVELLED, SIX_DOF, State
from fieldcal.core.network.problem import Network, rotation_defect
from fieldcal.core.transforms import rotation_aligning
from fieldcal.errors import GeometryError

MIN_COMMON = 3
MAX_FIT_POINTS = 60


def level_rotation(spec) -> np.ndarray:
    """R_lev: the station frame turned so that its level reading points up (identity for 6-DOF)."""
    if spec.up_station is None or spec.kind == SIX_DOF:
        return np.eye(3)
    return rotation_aligning(spec.up_station, [0.0, 0.0, 1.0])


def reference_station(net: Network) -> int:
    """The station that defines the computation frame: the datum station, else the one with the most
    shots (among the gravity-tied ones when there are any)."""
    names = [s.name for s in net.stations]
    if net.datum.kind == "station":
        return names.index(net.datum.station)
    counts = np.bincount(net.shots.station, minlength=len(names)).astype(float)
    if rotation_defect(net.stations) == 1:
        counts[[s.kind == SIX_DOF for s in net.stations]] = -1
    return int(np.argmax(counts))


def start_state(net: Network, reference: int | None) -> State:
    m, n = len(net.stations), len(net.point_names)
    R_lev = np.array([level_rotation(s) for s in net.stations])
    state = State(np.full((n, 3), np.nan), np.zeros((m, 3)), np.repeat(np.eye(3)[None], m, 0),
                  np.zeros(m), R_lev, np.zeros(m), net.stations)
    known = np.zeros(n, bool)
    shots = net.shots
    if net.datum.kind in ("fixed", "weighted"):
        index = {n: j for j, n in enumerate(net.point_names)}
        for name, xyz in net.datum.nominal.items():
            if name not in index:
                continue
            j = index[name]
            state.points[j] = xyz
            known[j] = True
    placed = np.zeros(m, bool)

    def place(i: int, R: np.ndarray, c: np.ndarray) -> None:
        placed[i] = True
        state.R[i], state.c[i] = R, c
        spec = net.stations[i]
        if spec.kind == LEVELLED:
            Rz = R @ R_lev[i].T
            state.theta[i] = float(np.arctan2(Rz[1, 0], Rz[0, 0]))
            state.set_levelled(i)
        sel = np.flatnonzero(shots.station == i)
        xyz = shots.xyz[sel] @ state.R[i].T + c
        for j, p in zip(shots.point[sel], xyz):
            if not known[j]:
                state.points[j] = p
                known[j] = True

    if reference is not None:
        place(reference, R_lev[reference].copy(), np.zeros(3))
    while not placed.all():
        best, best_common = -1, -1
        for i in np.flatnonzero(~placed):
            sel = shots.station == i
            common = len(set(shots.point[sel][known[shots.point[sel]]].tolist()))
            if common > best_common:
                best, best_common = int(i), common
        if best_common < MIN_COMMON:
            raise GeometryError(_unplaced_message(net, placed, known), hint=_unplaced_hint(net))
        sel = np.flatnonzero(shots.station == best)
        pts = shots.point[sel]
        keep = known[pts]
        _, first = np.unique(pts[keep], return_index=True)
        idx = sel[keep][first]
        if len(idx) > MAX_FIT_POINTS:     # start values need only a well-spread subset
            idx = idx[np.linspace(0, len(idx) - 1, MAX_FIT_POINTS).round().astype(int)]
        spec = net.stations[best]
        up = spec.up_station if spec.kind != SIX_DOF and spec.up_station is not None else None
        if spec.kind != SIX_DOF and up is None:
            up = np.array([0.0, 0.0, 1.0])
        names = [net.point_names[j] for j in shots.point[idx]]
        try:
            res = fit(names, shots.xyz[idx], state.points[shots.point[idx]], up=up)
        except GeometryError as exc:
            raise GeometryError(f"station {spec.name}: {exc.message}", hint=exc.hint) from None
        place(best, res.transform.R, res.transform.t)
    return state


def _unplaced_message(net: Network, placed, known) -> str:
    shots = net.shots
    worst = None
    for i in np.flatnonzero(~placed):
        sel = shots.station == i
        common = sorted({net.point_names[j] for j in shots.point[sel] if known[j]})
        if worst is None or len(common) > len(worst[1]):
            worst = (net.stations[i].name, common)
    name, common = worst
    if not placed.any():
        return (f"no station shares {MIN_COMMON} points with the datum (station {name} has "
                f"{len(common)}{': ' + ', '.join(common) if common else ''})")
    return (f"station {name} shares only {len(common)} point(s){' (' + ', '.join(common) + ')' if common else ''} "
            f"with the rest of the network: it needs at least {MIN_COMMON}")


def _unplaced_hint(net: Network) -> str:
    return "measure more common points from that station, or check the point names (rename:)"


__all__ = ["start_state", "reference_station", "level_rotation"]
