"""Sparse normal equations with the points eliminated by 3x3 blocks (docs/network.md, "Solver").

Unknowns split in two: P-side points (3 each, block-diagonal normal matrix N_pp) and the
S-side (station parameters, plus the points that a distance couples to another point). Every
observation block is whitened (l_w = L^T l, J_w = L^T J with W = L L^T) and given as parts:

    ("P", point_index (m,), J (m, k, 3))      a P-side point, index -1 = not an unknown
    ("S", columns (m, w), J (m, k, w))        S-side columns, -1 = not an unknown

The reduced (Schur) system S = N_ss - N_sp N_pp^-1 N_ps is dense and small (6 per station) and
is factored by Cholesky; covariances follow without a full inverse:
Q_ss = S^-1, Q_pp,j = N_pp,j^-1 + Y_j Q_ss Y_j^T, Q_ps,j = -Y_j Q_ss with Y_j = N_pp,j^-1 N_ps,j.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.errors import GeometryError


@dataclass
class Block:
    """One kind of observation, whitened: l (m, k) and its parts (see the module docstring)."""

    kind: str
    l: np.ndarray
    parts: list
    L: np.ndarray | None = None   # (m, k, k) lower factor of the weight matrix, for statistics


def _clean(idx: np.ndarray, J: np.ndarray, axis_cols: bool):
    """Zero the Jacobian where the index is -1 and make the index safe to gather with."""
    bad = idx < 0
    if bad.any():
        J = J.copy()
        if axis_cols:
            J[np.broadcast_to(bad[:, None, :], J.shape)] = 0.0
        else:
            J[bad] = 0.0
        idx = np.where(bad, 0, idx)
    return idx, J


def _parts(blk: Block, kind: str) -> list:
    """The block's parts of one side, cleaned; parts without any unknown are left out."""
    return [_clean(i, J, kind == "S") for k, i, J in blk.parts if k == kind and np.any(i >= 0)]


@dataclass
class Normal:
    Npp: np.ndarray     # (n_p, 3, 3)
    bp: np.ndarray      # (n_p, 3)
    Nss: np.ndarray     # (n_s, n_s)
    bs: np.ndarray      # (n_s,)
    Nps: np.ndarray     # (n_p, 3, n_s)
    cost: float


def assemble(blocks: list[Block], n_p: int, n_s: int) -> Normal:
    Npp = np.zeros(n_p * 9)
    bp = np.zeros(n_p * 3)
    Nss = np.zeros(n_s * n_s)
    bs = np.zeros(n_s)
    Nps = np.zeros(n_p * 3 * n_s)
    cost = 0.0
    for blk in blocks:
        if len(blk.l) == 0:
            continue
        l = blk.l
        cost += float(np.sum(l * l))
        P = _parts(blk, "P")
        S = _parts(blk, "S")
        for pi, Jp in P:
            JpT = np.transpose(Jp, (0, 2, 1))
            NT = JpT @ Jp
            Npp += np.bincount((pi[:, None] * 9 + np.arange(9)).ravel(), NT.reshape(-1), minlength=n_p * 9)
            g = (JpT @ l[:, :, None])[:, :, 0]
            bp += np.bincount((pi[:, None] * 3 + np.arange(3)).ravel(), g.reshape(-1), minlength=n_p * 3)
            for cols, Js in S:
                X = JpT @ Js
                idx = ((pi[:, None] * 3 + np.arange(3))[:, :, None] * n_s + cols[:, None, :])
                Nps += np.bincount(idx.ravel(), X.ravel(), minlength=n_p * 3 * n_s)
        for a, (ca, Ja) in enumerate(S):
            JaT = np.transpose(Ja, (0, 2, 1))
            g = (JaT @ l[:, :, None])[:, :, 0]
            bs += np.bincount(ca.ravel(), g.ravel(), minlength=n_s)
            for cb, Jb in S[a:]:
                X = JaT @ Jb
                idx = ca[:, :, None] * n_s + cb[:, None, :]
                add = np.bincount(idx.ravel(), X.ravel(), minlength=n_s * n_s)
                Nss += add
                if cb is not ca:
                    Nss += add.reshape(n_s, n_s).T.ravel()
    return Normal(Npp.reshape(n_p, 3, 3), bp.reshape(n_p, 3), Nss.reshape(n_s, n_s), bs,
                  Nps.reshape(n_p, 3, n_s), cost)


@dataclass
class Factor:
    Npp_inv: np.ndarray   # (n_p, 3, 3)
    Y: np.ndarray         # (n_p, 3, n_s)
    cho: tuple            # Cholesky of the reduced matrix S


def factor(nm: Normal, damping: float = 0.0, describe=None) -> Factor:
    """Eliminate the points and factor the reduced system; GeometryError when it is singular."""
    Npp, Nss = nm.Npp, nm.Nss
    if damping:
        Npp = Npp + damping * np.einsum("nii->ni", Npp)[:, :, None] * np.eye(3)
        Nss = Nss + damping * np.diag(np.diag(Nss))
    try:
        Lp = np.linalg.cholesky(Npp)
    except np.linalg.LinAlgError:
        bad = [j for j in range(len(Npp)) if np.linalg.eigvalsh(Npp[j]).min() <= 0]
        what = describe("point", bad[0]) if describe and bad else "a point"
        raise GeometryError(f"{what} is not determined by its observations",
                            hint="a point needs a shot (Hz, V, D) from at least one station") from None
    Li = np.linalg.inv(Lp)
    Npp_inv = np.transpose(Li, (0, 2, 1)) @ Li
    Y = Npp_inv @ nm.Nps
    n_s = Nss.shape[0]
    S = Nss - nm.Nps.reshape(-1, n_s).T @ Y.reshape(-1, n_s)
    S = 0.5 * (S + S.T)
    if n_s == 0:
        return Factor(Npp_inv, Y, (np.zeros((0, 0)), True))
    scale = np.sqrt(np.abs(np.diag(S)))
    scale[scale == 0] = 1.0
    Sn = S / scale[:, None] / scale[None, :]
    try:
        cho = np.linalg.cholesky(Sn)
        ok = bool(np.all(np.diag(cho) > 1e-7))
    except np.linalg.LinAlgError:
        ok = False
    if not ok:
        raise GeometryError("the datum does not determine the network (the reduced normal matrix is singular)",
                            hint="give enough datum points or fix a station; each station needs three "
                                 "well-spread points shared with the rest")
    return Factor(Npp_inv, Y, (cho, scale))


def solve(f: Factor, nm: Normal) -> tuple[np.ndarray, np.ndarray]:
    """(dx_p (n_p, 3), dx_s (n_s,)) of the factored system."""
    n_s = nm.Nss.shape[0]
    bp_red = np.einsum("nab,nb->na", f.Npp_inv, nm.bp)
    if n_s:
        rhs = nm.bs - nm.Nps.reshape(-1, n_s).T @ bp_red.ravel()
        cho, scale = f.cho
        dx_s = _cho_solve(cho, rhs / scale) / scale
    else:
        dx_s = np.zeros(0)
    dx_p = bp_red - np.einsum("nas,s->na", f.Y, dx_s)
    return dx_p, dx_s


def _cho_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with L L^T x = b (numpy only: scipy.linalg would cost the CLI a fifth of a second)."""
    return np.linalg.solve(L.T, np.linalg.solve(L, b))


@dataclass
class Covariance:
    Qpp: np.ndarray   # (n_p, 3, 3)
    Qss: np.ndarray   # (n_s, n_s)
    Z: np.ndarray     # (n_p, 3, n_s) = Y Q_ss; Q_ps = -Z


def covariance(f: Factor) -> Covariance:
    n_s = f.Y.shape[2]
    if n_s:
        cho, scale = f.cho
        Li = np.linalg.inv(cho)
        Qss = (Li.T @ Li) / scale[:, None] / scale[None, :]
        Qss = 0.5 * (Qss + Qss.T)
    else:
        Qss = np.zeros((0, 0))
    n_p = f.Y.shape[0]
    Z = (f.Y.reshape(-1, n_s) @ Qss).reshape(n_p, 3, n_s)
    Qpp = f.Npp_inv + Z @ np.transpose(f.Y, (0, 2, 1))
    return Covariance(Qpp, Qss, Z)


def hat_blocks(blk: Block, cov: Covariance) -> np.ndarray:
    """Diagonal blocks (m, k, k) of J_w Q J_w^T for one whitened observation block."""
    m, k = blk.l.shape
    H = np.zeros((m, k, k))
    P = _parts(blk, "P")
    S = _parts(blk, "S")
    for pi, Jp in P:
        H += Jp @ cov.Qpp[pi] @ np.transpose(Jp, (0, 2, 1))
        for cols, Js in S:
            Qps = -cov.Z[pi[:, None, None], np.arange(3)[None, :, None], cols[:, None, :]]
            X = Jp @ Qps @ np.transpose(Js, (0, 2, 1))
            H += X + np.transpose(X, (0, 2, 1))
    for ca, Ja in S:
        for cb, Jb in S:
            Qab = cov.Qss[ca[:, :, None], cb[:, None, :]]
            H += Ja @ Qab @ np.transpose(Jb, (0, 2, 1))
    return H


def influence(blk: Block, cov: Covariance, point_part: int = 0) -> np.ndarray | None:
    """(m, 3, k): d(point of part `point_part`)/d(whitened obs), Q_{j,.} J_w^T, for MDB effects."""
    P = _parts(blk, "P")
    S = _parts(blk, "S")
    if len(P) <= point_part:
        return None
    pi, Jp = P[point_part]
    G = cov.Qpp[pi] @ np.transpose(Jp, (0, 2, 1))
    for cols, Js in S:
        Qps = -cov.Z[pi[:, None, None], np.arange(3)[None, :, None], cols[:, None, :]]
        G = G + Qps @ np.transpose(Js, (0, 2, 1))
    raw = next(i for k, i, _ in blk.parts if k == "P" and np.any(i >= 0))
    # a point that a distance couples sits in the station system (its "S" part follows its "P" part):
    # its row of Q is Q_ss and Q_sp = -Z^T there (docs/network.md, "Solver")
    k0 = [n for n, (k, i, _) in enumerate(blk.parts) if k == "P" and np.any(i >= 0)][point_part]
    side = blk.parts[k0 + 1][1] if k0 + 1 < len(blk.parts) and blk.parts[k0 + 1][0] == "S" else None
    on_s = (raw < 0) & (side[:, 0] >= 0) if side is not None and side.ndim == 2 else np.zeros(len(raw), bool)
    if on_s.any():
        ptc = side[on_s]
        Gs = np.zeros((int(on_s.sum()), 3, G.shape[2]))
        for pj, Jp in P:
            Qsp = -np.transpose(cov.Z[pj[on_s][:, None, None], np.arange(3)[None, :, None], ptc[:, None, :]],
                                (0, 2, 1))
            Gs += Qsp @ np.transpose(Jp[on_s], (0, 2, 1))
        for cols, Js in S:
            Gs += cov.Qss[ptc[:, :, None], cols[on_s][:, None, :]] @ np.transpose(Js[on_s], (0, 2, 1))
        G[on_s] = Gs
    G[(raw < 0) & ~on_s] = np.nan          # fixed points: not reported
    return G
