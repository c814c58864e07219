"""Unknown layout and the whitened observation blocks of one linearisation (docs/network.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.core.network.model import LEVEL_OBSERVED, LEVELLED, State, apply_station_step, level_model, shot_model
from fieldcal.core.network.normal import Block
from fieldcal.core.network.problem import Network, rotation_defect


@dataclass
class Layout:
    """Where each unknown lives: P-side point index, S-side columns (-1 = not an unknown)."""

    pcol: np.ndarray          # (n_pts,)
    scol: np.ndarray          # (n_pts, 3)
    station_cols: np.ndarray  # (m, 7) slots: dc(3), rotation (3 or 1), range scale
    n_p: int
    n_s: int
    held: list                # (station index, slot) held by the computation datum
    fixed_points: np.ndarray  # (n_pts,) bool


def held_slots(net: Network, ref: int) -> list[int]:
    """Slots of the reference station that remove the datum defect (position, rotation)."""
    spec = net.stations[ref]
    if rotation_defect(net.stations) == 3:
        return [0, 1, 2, 3, 4, 5]
    return [0, 1, 2, 3] if spec.kind == LEVELLED else [0, 1, 2, 5]


def make_layout(net: Network, ref: int | None) -> Layout:
    n_pts, m = len(net.point_names), len(net.stations)
    fixed = np.zeros(n_pts, bool)
    if net.datum.kind == "fixed":
        index = {n: j for j, n in enumerate(net.point_names)}
        for name in net.datum.nominal:
            if name in index:
                fixed[index[name]] = True
    s_side = np.zeros(n_pts, bool)
    if len(net.distances):
        s_side[net.distances.i] = True
        s_side[net.distances.j] = True
    s_side &= ~fixed
    held = [(ref, k) for k in held_slots(net, ref)] if ref is not None else []
    station_cols = -np.ones((m, 7), int)
    col = 0
    held_set = set(held)
    for i, spec in enumerate(net.stations):
        for k in range(spec.width):
            if (i, k) not in held_set:
                station_cols[i, k] = col
                col += 1
    scol = -np.ones((n_pts, 3), int)
    for j in np.flatnonzero(s_side):
        scol[j] = np.arange(col, col + 3)
        col += 3
    p_side = ~fixed & ~s_side
    pcol = -np.ones(n_pts, int)
    pcol[p_side] = np.arange(int(p_side.sum()))
    return Layout(pcol, scol, station_cols, int(p_side.sum()), col, held, fixed)


@dataclass
class Weights:
    """Lower factors L of the weight matrices (W = L L^T), fixed for the whole adjustment."""

    shots: np.ndarray    # (n, 3, 3)
    dist: np.ndarray     # (nd, 1, 1)
    nominal: np.ndarray  # (nn, 3, 3)
    nominal_idx: np.ndarray
    nominal_xyz: np.ndarray
    level_idx: np.ndarray
    level: np.ndarray    # (nl, 2, 2)


def lower_of_inverse(cov: np.ndarray) -> np.ndarray:
    """L with L L^T = cov^-1, batched (n, k, k)."""
    W = np.linalg.inv(cov)
    W = 0.5 * (W + np.transpose(W, (0, 2, 1)))
    return np.linalg.cholesky(W)


def make_weights(net: Network) -> Weights:
    Ls = lower_of_inverse(net.shots.cov)
    Ld = (1.0 / net.distances.sigma_mm).reshape(-1, 1, 1)
    index = {n: j for j, n in enumerate(net.point_names)}
    names = [n for n in net.datum.nominal if n in index] if net.datum.kind == "weighted" else []
    n_idx = np.array([index[n] for n in names], int)
    n_xyz = np.array([net.datum.nominal[n] for n in names], float).reshape(-1, 3)
    n_cov = np.array([net.datum.nominal_cov[n] for n in names], float).reshape(-1, 3, 3)
    Ln = lower_of_inverse(n_cov) if len(names) else np.zeros((0, 3, 3))
    lv = [i for i, s in enumerate(net.stations) if s.kind == LEVEL_OBSERVED]
    Ll = np.array([np.eye(2) / net.stations[i].sigma_level_rad for i in lv]).reshape(-1, 2, 2)
    return Weights(Ls, Ld, Ln, n_idx, n_xyz, np.array(lv, int), Ll)


def _whiten(L, l, Js):
    Lt = np.transpose(L, (0, 2, 1))
    lw = (Lt @ l[:, :, None])[:, :, 0]
    return lw, [Lt @ J for J in Js]


def build_blocks(net: Network, lay: Layout, w: Weights, state: State, active: np.ndarray,
                 dist_active: np.ndarray) -> list[Block]:
    """The whitened blocks at ``state`` (active shots and distances only)."""
    blocks = []
    sh = net.shots
    idx = np.flatnonzero(active)
    rot_kind = np.array([s.n_rot for s in net.stations])
    has_scale = np.array([s.range_scale for s in net.stations])
    st, pt = sh.station[idx], sh.point[idx]
    l, Jp, Js = shot_model(state, st, pt, sh.hvd[idx], rot_kind, has_scale)
    L = w.shots[idx]
    lw, (Jpw, Jsw) = _whiten(L, l, (Jp, Js))
    blocks.append(Block("shot", lw, [("P", lay.pcol[pt], Jpw), ("S", lay.scol[pt], Jpw),
                                     ("S", lay.station_cols[st], Jsw)], L))
    didx = np.flatnonzero(dist_active)
    if len(didx):
        d = net.distances
        i, j = d.i[didx], d.j[didx]
        diff = state.points[i] - state.points[j]
        length = np.linalg.norm(diff, axis=1)
        l = (d.d_mm[didx] - length)[:, None]
        Ji = (diff / length[:, None])[:, None, :]
        L = w.dist[didx]
        lw, (Jiw, Jjw) = _whiten(L, l, (Ji, -Ji))
        blocks.append(Block("dist", lw, [("P", lay.pcol[i], Jiw), ("S", lay.scol[i], Jiw),
                                         ("P", lay.pcol[j], Jjw), ("S", lay.scol[j], Jjw)], L))
    if len(w.nominal_idx):
        j = w.nominal_idx
        l = w.nominal_xyz - state.points[j]
        J = np.repeat(np.eye(3)[None], len(j), 0)
        lw, (Jw,) = _whiten(w.nominal, l, (J,))
        blocks.append(Block("nominal", lw, [("P", lay.pcol[j], Jw), ("S", lay.scol[j], Jw)], w.nominal))
    if len(w.level_idx):
        ls, Js = [], []
        for i in w.level_idx:
            li, Ji = level_model(state, int(i), net.stations[int(i)])
            ls.append(li)
            Js.append(Ji)
        lw, (Jw,) = _whiten(w.level, np.array(ls), (np.array(Js),))
        blocks.append(Block("level", lw, [("S", lay.station_cols[w.level_idx][:, 3:6], Jw)], w.level))
    return blocks


def apply_step(net: Network, lay: Layout, state: State, dx_p: np.ndarray, dx_s: np.ndarray) -> dict:
    """state += step; returns the largest position (mm), rotation (rad) and scale changes."""
    pts = lay.pcol >= 0
    state.points[pts] += dx_p[lay.pcol[pts]]
    sp = lay.scol[:, 0] >= 0
    state.points[sp] += dx_s[lay.scol[sp]]
    big = {"mm": float(np.abs(dx_p).max(initial=0.0)), "rad": 0.0, "scale": 0.0}
    if sp.any():
        big["mm"] = max(big["mm"], float(np.abs(dx_s[lay.scol[sp]]).max()))
    for i, spec in enumerate(net.stations):
        cols = lay.station_cols[i, :spec.width]
        step = np.where(cols >= 0, dx_s[np.maximum(cols, 0)] if len(dx_s) else 0.0, 0.0)
        apply_station_step(state, i, spec, step)
        big["mm"] = max(big["mm"], float(np.abs(step[0:3]).max()))
        big["rad"] = max(big["rad"], float(np.abs(step[3:3 + spec.n_rot]).max()))
        if spec.range_scale:
            big["scale"] = max(big["scale"], abs(float(step[-1])))
    return big


__all__ = ["Layout", "make_layout", "make_weights", "build_blocks", "apply_step"]
