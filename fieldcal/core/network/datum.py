"""Datum: defect checks and the free-network S-transformation (docs/network.md, "Datum").

A free datum is computed with a minimal constraint (the reference station's position and
the defect part of its rotation held) and then S-transformed to inner constraints over the
chosen points K: the coordinates by the rigid fit (6- or 4-DOF) of their solution onto
their start values, the covariance by Q_K = S Q S^T with S = I - G (G_K^T G_K)^-1 G_K^T E_K,
G the datum-defect basis (translations, rotations). Only the few products of Q with G are
formed; no full inverse.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.core.bestfit import fit
from fieldcal.core.network.blocks import Layout
from fieldcal.core.network.model import LEVELLED, State, skew
from fieldcal.core.network.normal import Covariance, Factor
from fieldcal.core.network.problem import Network, rotation_defect
from fieldcal.errors import GeometryError, InputError


def datum_points(net: Network) -> list[int]:
    """Indices of the points that carry the datum (free: K; fixed / weighted: the nominals)."""
    d = net.datum
    names = net.point_names
    if d.kind == "free":
        chosen = names if d.points is None else d.points
        index = {n: j for j, n in enumerate(names)}
        missing = [p for p in chosen if p not in index]
        if missing:
            raise InputError(f"unknown datum point {missing[0]!r}: no station measured it",
                             hint="name measured points under datum: free: [...], or use free: all")
        return [index[p] for p in dict.fromkeys(chosen)]
    if d.kind in ("fixed", "weighted"):
        index = {n: j for j, n in enumerate(names)}
        return [index[p] for p in d.nominal if p in index]
    return []


def check_datum(net: Network) -> None:
    d = net.datum
    if d.kind == "station":
        if d.station not in [s.name for s in net.stations]:
            raise InputError(f"unknown datum station {d.station!r}",
                             hint="stations: " + ", ".join(s.name for s in net.stations))
        return
    if d.kind in ("fixed", "weighted"):
        known = set(net.point_names)
        missing = [p for p in d.nominal if p not in known]
        if len(d.nominal) - len(missing) < 3:
            raise GeometryError(f"the {d.kind} datum has {len(d.nominal) - len(missing)} measured nominal "
                                "point(s): it needs at least 3", hint="check the nominal names against the exports")
    K = datum_points(net)
    if d.kind == "free" and len(K) < 3:
        raise GeometryError(f"a free datum needs at least 3 points, got {len(K)}",
                            hint="list more points under datum: free:, or use free: all")


def _g_point(p: np.ndarray, rot: int) -> np.ndarray:
    """(n, 3, d) datum-defect basis at points p (centred)."""
    n = len(p)
    G = np.zeros((n, 3, 3 + rot))
    G[:, :, :3] = np.eye(3)
    if rot == 3:

        G[:, :, 3:] = -skew(p)
    else:
        G[:, 0, 3], G[:, 1, 3] = -p[:, 1], p[:, 0]
    return G


@dataclass
class Transformed:
    Qpp: np.ndarray     # (n_p, 3, 3)
    Qss: np.ndarray     # (n_sf, n_sf) over all station slots and S-points, held ones included
    cols_full: np.ndarray   # (m, 7) station slot -> column of Qss (-1 absent)
    scol_full: np.ndarray   # (n_pts, 3)


def full_columns(net: Network, lay: Layout):
    """Station slots and S-side points in a column space that includes the held slots."""
    cols_full = lay.station_cols.copy()
    extra = lay.n_s
    for i, k in lay.held:
        cols_full[i, k] = extra
        extra += 1
    return cols_full, lay.scol.copy(), extra


def embed(cov: Covariance, f: Factor, lay: Layout, n_full: int):
    """Qss, Z, Y padded with zero rows/columns for the held slots."""
    n_s = lay.n_s
    Qss = np.zeros((n_full, n_full))
    Qss[:n_s, :n_s] = cov.Qss
    Z = np.zeros(cov.Z.shape[:2] + (n_full,))
    Z[:, :, :n_s] = cov.Z
    Y = np.zeros(f.Y.shape[:2] + (n_full,))
    Y[:, :, :n_s] = f.Y
    return Qss, Z, Y


def free_transform(net: Network, lay: Layout, state: State, start: State, cov: Covariance, f: Factor,
                   K: list[int]) -> Transformed:
    """Move ``state`` to the inner-constraint datum over K (in place) and S-transform the covariance."""
    rot = rotation_defect(net.stations)
    d = 3 + rot
    cols_full, scol, n_full = full_columns(net, lay)
    Qss, Z, Y = embed(cov, f, lay, n_full)
    K = np.asarray(K, int)
    centre = state.points[K].mean(axis=0)
    # basis at the (pre-transform) solution
    Gp = _g_point(state.points - centre, rot)                     # (n_pts, 3, d)
    GS = np.zeros((n_full, d))
    for i, spec in enumerate(net.stations):
        cs = cols_full[i]
        g = _g_point((state.c[i] - centre)[None], rot)[0]
        GS[cs[0:3]] = g
        if spec.kind == LEVELLED:
            GS[cs[3], 3] = 1.0
        elif rot == 3:
            GS[cs[3:6], 3:] = state.R[i].T
        else:
            GS[cs[3:6], 3] = state.R[i].T[:, 2]
    sp = scol[:, 0] >= 0
    for j in np.flatnonzero(sp):
        GS[scol[j]] = Gp[j]
    GK = Gp[K].reshape(-1, d)
    GtG = GK.T @ GK
    ev = np.linalg.eigvalsh(GtG / np.abs(np.diag(GtG)).max())
    if ev.min() < 1e-12:
        names = ", ".join(net.point_names[j] for j in K)
        raise GeometryError(f"the free datum points ({names}) are collinear: they cannot fix the network's "
                            "rotation", hint="list at least three well-spread, non-collinear points under "
                                             "datum: free:")
    Ginv = np.linalg.inv(GtG)
    inK = np.zeros(len(net.point_names), bool)
    inK[K] = True
    GSK = np.zeros_like(GS)
    for j in K:
        if sp[j]:
            GSK[scol[j]] = Gp[j]
    pj = np.flatnonzero(lay.pcol >= 0)            # point index of each P-side slot, in P order
    order = np.empty(lay.n_p, int)
    order[lay.pcol[pj]] = pj
    GP = Gp[order]                                 # (n_p, 3, d)
    kP = inK[order]
    A_GZ = np.einsum("nad,nas->ds", GP[kP], Z[kP])
    B = A_GZ - GSK.T @ Qss
    T_P = np.einsum("de,nea->nda", Ginv, np.einsum("nad,nab->ndb", GP, f.Npp_inv) * kP[:, None, None]
                    + np.einsum("ds,nas->nda", B, Y))          # (n_p, d, 3)
    T_S = -Ginv @ B                                              # (d, n_full)
    C = (np.einsum("nda,nae->de", T_P[kP], GP[kP]) + T_S @ GSK) @ Ginv
    GT = np.einsum("nad,ndb->nab", GP, T_P)
    Qpp = cov.Qpp - GT - np.transpose(GT, (0, 2, 1)) + np.einsum("nad,de,nbe->nab", GP, C, GP)
    Qs = Qss - GS @ T_S - T_S.T @ GS.T + GS @ C @ GS.T
    # the coordinates: the rigid fit of the K solution onto their start values
    up = None if rot == 3 else [0.0, 0.0, 1.0]
    names = [net.point_names[j] for j in K]
    try:
        T = fit(names, state.points[K], start.points[K], up=up).transform
    except GeometryError as exc:
        raise GeometryError(f"the free datum points {exc.message}", hint=exc.hint) from None
    R, t = T.R, T.t
    state.points[:] = state.points @ R.T + t
    state.c[:] = state.c @ R.T + t
    for i, spec in enumerate(net.stations):
        state.R[i] = R @ state.R[i]
        if spec.kind == LEVELLED:
            Rz = state.R[i] @ state.R_lev[i].T
            state.theta[i] = float(np.arctan2(Rz[1, 0], Rz[0, 0]))
            state.set_levelled(i)
    Qpp = np.einsum("ij,njk,lk->nil", R, Qpp, R)
    rotS = np.eye(n_full)
    for i in range(len(net.stations)):
        c3 = cols_full[i, 0:3]
        rotS[np.ix_(c3, c3)] = R
    for j in np.flatnonzero(sp):
        rotS[np.ix_(scol[j], scol[j])] = R
    Qs = rotS @ Qs @ rotS.T
    return Transformed(_pp_all(net, lay, Qpp, Qs, scol), Qs, cols_full, scol)


def _pp_all(net: Network, lay: Layout, Qpp_P: np.ndarray, Qs: np.ndarray, scol: np.ndarray) -> np.ndarray:
    """(n_pts, 3, 3) covariance of every point (zeros for fixed points)."""
    out = np.zeros((len(net.point_names), 3, 3))
    p = lay.pcol >= 0
    out[p] = Qpp_P[lay.pcol[p]]
    for j in np.flatnonzero(scol[:, 0] >= 0):
        out[j] = Qs[np.ix_(scol[j], scol[j])]
    return out


def plain(net: Network, lay: Layout, cov: Covariance, f: Factor) -> Transformed:
    """The covariance as computed (fixed, weighted and station datums), in the same shape."""
    cols_full, scol, n_full = full_columns(net, lay)
    Qss, _, _ = embed(cov, f, lay, n_full)
    return Transformed(_pp_all(net, lay, cov.Qpp, Qss, scol), Qss, cols_full, scol)
