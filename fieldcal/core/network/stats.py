"""Statistics of an adjustment (docs/network.md, "Statistics").

With W = L L^T per observation block, whitened residuals v_w = L^T v (v = adjusted - observed)
and H = J_w Q J_w^T (its diagonal blocks):

    redundancy  r_i = diag(L^-T (I - H) L^T)_i        (sum over all rows = the redundancy)
    Baarda      w_i = (W v)_i / sqrt((W Q_vv W)_ii),   W Q_vv W = L (I - H) L^T
    Pope        tau_i = w_i / sigma0_hat
    MDB         nabla_i = delta0 / sqrt((W Q_vv W)_ii),  delta0 = z(1 - alpha_i/2) + z(power)
    estimate    e_i = -(W v)_i / (W Q_vv W)_ii

For uncorrelated observations these are the textbook v_i / (sigma_i sqrt(r_i)),
delta0 sigma_i / sqrt(r_i) and -v_i / r_i. Critical values use the Sidak correction
alpha_i = 1 - (1 - alpha)^(1/n) over the n tested observations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.core.network import distributions as dist
from fieldcal.core.network.normal import Block, Covariance, hat_blocks, influence

K95_3D = float(np.sqrt(dist.chi2_isf(0.05, 3)))     # sqrt of the 95 % quantile of chi2(3)


@dataclass
class BlockStats:
    kind: str
    v: np.ndarray          # (m, k) residual, adjusted - observed, observation units
    r: np.ndarray          # (m, k) redundancy numbers
    w: np.ndarray          # (m, k) Baarda w
    mdb: np.ndarray        # (m, k) observation units (inf where r = 0)
    estimate: np.ndarray   # (m, k) estimated gross error, observation units
    effect_mm: np.ndarray | None   # (m, k) |displacement of the shot's point| caused by the MDB


def block_stats(blk: Block, cov: Covariance, delta0: float, with_effect: bool) -> BlockStats:
    m, k = blk.l.shape
    L = blk.L
    H = hat_blocks(blk, cov)
    IH = np.eye(k)[None] - H
    vw = -blk.l
    v = np.linalg.solve(np.transpose(L, (0, 2, 1)), vw[:, :, None])[:, :, 0]
    Wv = np.einsum("mij,mj->mi", L, vw)
    M = np.einsum("mij,mjk,mlk->mil", L, IH, L)
    dM = np.einsum("mii->mi", M)
    Lt_inv = np.linalg.inv(np.transpose(L, (0, 2, 1)))
    r = np.einsum("mij,mjk,mki->mi", Lt_inv, IH, np.transpose(L, (0, 2, 1)))
    ok = dM > 1e-12 * np.einsum("mii->mi", np.einsum("mij,mkj->mik", L, L))
    safe = np.where(ok, dM, 1.0)
    w = np.where(ok, Wv / np.sqrt(safe), 0.0)
    mdb = np.where(ok, delta0 / np.sqrt(safe), np.inf)
    est = np.where(ok, -Wv / safe, 0.0)
    eff = None
    if with_effect:
        G = influence(blk, cov)
        if G is not None:
            dirs = np.einsum("mpk,mik->mip", G, L)     # (m, k rows i, 3): d point / d obs i per unit
            eff = np.linalg.norm(dirs, axis=2) * np.where(np.isfinite(mdb), mdb, 0.0)
            eff[~np.isfinite(mdb)] = np.inf
    return BlockStats(blk.kind, v, np.where(ok, r, 0.0), w, mdb, est, eff)


@dataclass
class Critical:
    alpha: float
    alpha_i: float
    n_tests: int
    w: float
    tau: float
    delta0: float


def critical_values(alpha: float, power: float, n_tests: int, dof: int) -> Critical:
    n = max(n_tests, 1)
    alpha_i = -np.expm1(np.log1p(-alpha) / n)           # Sidak: 1 - (1 - alpha)^(1/n)
    cw = dist.norm_isf(alpha_i / 2)
    delta0 = cw + dist.norm_ppf(power)
    if dof > 1:
        t = dist.t_isf(alpha_i / 2, dof - 1)
        ctau = float(np.sqrt(dof) * t / np.sqrt(dof - 1 + t * t))
    else:
        ctau = float("nan")
    return Critical(alpha, float(alpha_i), n, cw, ctau, delta0)


def global_test(chi2: float, dof: int, alpha: float) -> dict:
    """Two-sided chi-square test of v^T W v with dof degrees of freedom (a priori sigma0 = 1)."""
    if dof <= 0:
        return {"chi2": chi2, "lower": None, "upper": None, "outcome": "fail" if dof < 0 else "pass"}
    lower = dist.chi2_ppf(alpha / 2, dof)
    upper = dist.chi2_isf(alpha / 2, dof)
    return {"chi2": float(chi2), "lower": lower, "upper": upper,
            "outcome": "pass" if lower <= chi2 <= upper else "fail"}


def ellipsoid_axes(cov: np.ndarray, k: float = K95_3D) -> np.ndarray:
    """(n, 3) semi-axes of the 95 % ellipsoids of (n, 3, 3) covariances, largest first."""
    ev = np.linalg.eigvalsh(cov)
    return k * np.sqrt(np.clip(ev[:, ::-1], 0.0, None))
