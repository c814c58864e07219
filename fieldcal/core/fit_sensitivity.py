"""First-order sensitivity of a best fit to its inputs, in closed form (docs/uncertainty.md).

A best fit (fieldcal.core.bestfit) minimises ``F = sum_i w_i ||s R a'_i + t - b_i||^2`` over
its free parameters p on a manifold of rotations, with ``a'_i = L(u) a_i`` (L the rotation
that levels the station when an up vector u is given, else the identity). At the minimum the
gradient g(p, x) = dF/dp vanishes for every input x, so by the implicit function theorem

    dp/dx = -(dg/dp)^-1 dg/dx,

where dg/dp is the full Hessian of F (the Gauss-Newton term J^T W J plus the residual terms
sum w_i r_i . d2y_i/dp2: the residuals of a real fit are not zero). Every term is a sum over
the used points, so the cost is linear in the points. The rotation is charted at the
solution: R = Exp(delta) R^ when all three rotations are free (the closed forms of Umeyama,
Wahba), else by the fit's own Euler angles R = Rz(rz) Ry(ry) Rx(rx) over the free ones (the
locked fits and the levelled 4-DOF fit).

The result is the Jacobian of the pose (tx, ty, tz, wx, wy, wz, s) - translation mm, small
rotation w (rad) with dR = [w]x R about the target frame's axes, scale - with respect to
(measured points flattened, nominal points flattened[, up]). Excluded points get zero columns.
"""

from __future__ import annotations

import numpy as np

from fieldcal.core.bestfit import _euler_xyz, _matrix_xyz
from fieldcal.core.transforms import rotation_aligning

_E = np.eye(3)
_K = np.array([[[0.0, 0, 0], [0, 0, -1], [0, 1, 0]],    # [x]x
               [[0.0, 0, 1], [0, 0, 0], [-1, 0, 0]],    # [y]x
               [[0.0, -1, 0], [1, 0, 0], [0, 0, 0]]])   # [z]x


def skew(v) -> np.ndarray:
    """[v]x: the matrix with [v]x q = v x q; stacks for v of shape (..., 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def _vee(S) -> np.ndarray:
    """The vector of the skew part of S (the inverse of skew)."""
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def _rotation_chart(R: np.ndarray, angles_free: tuple[str, ...]):
    """(D1, D2): first (k, 3, 3) and second (k, k, 3, 3) derivatives of R in the fit's chart.

    All of rx, ry, rz free: R = Exp(delta) R^ (k = 3). Else R = Rz Ry Rx over the free angles.
    """
    if len(angles_free) == 3:
        D1 = _K @ R
        D2 = 0.5 * (np.einsum("jab,kbc->jkac", _K, _K) + np.einsum("kab,jbc->jkac", _K, _K)) @ R
        return D1, D2
    rx, ry, rz = _euler_xyz(R)
    factors = [_matrix_xyz(0, 0, rz), _matrix_xyz(0, ry, 0), _matrix_xyz(rx, 0, 0)]  # R = Rz Ry Rx
    gen = {"rz": (0, _K[2]), "ry": (1, _K[1]), "rx": (2, _K[0])}
    order = [a for a in ("rx", "ry", "rz") if a in angles_free]

    def product(powers: dict[int, int]) -> np.ndarray:
        out = np.eye(3)
        for i, (F, G) in enumerate(zip(factors, (_K[2], _K[1], _K[0]))):
            out = out @ F @ np.linalg.matrix_power(G, powers.get(i, 0))
        return out

    D1 = np.array([product({gen[a][0]: 1}) for a in order]).reshape(len(order), 3, 3)
    D2 = np.zeros((len(order), len(order), 3, 3))
    for j, a in enumerate(order):
        for k, b in enumerate(order):
            ia, ib = gen[a][0], gen[b][0]
            D2[j, k] = product({ia: 2} if ia == ib else {ia: 1, ib: 1})
    return D1, D2


def _level_rotation_derivative(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(L, Omega): L = rotation_aligning(u/|u|, z) and the (3, 3) Omega with dL = [Omega du]x L."""
    n = float(np.linalg.norm(u))
    uh = u / n
    z = _E[2]
    L = rotation_aligning(uh, z)
    v, c = np.cross(uh, z), float(uh @ z)
    cols = np.empty((3, 3))
    if 1.0 + c > 1e-6:  # L = I + [v]x + [v]x^2 / (1 + c), differentiated in closed form
        V = skew(v)
        for j in range(3):
            dV = skew(np.cross(_E[j], z))
            dL = dV + (dV @ V + V @ dV) / (1.0 + c) - (V @ V) * z[j] / (1.0 + c) ** 2
            cols[:, j] = _vee(dL @ L.T)
    else:  # up (nearly) pointing down: the aligning rotation's own branch, differenced
        h = 1e-7
        for j in range(3):
            dL = (rotation_aligning(uh + h * _E[j], z) - rotation_aligning(uh - h * _E[j], z)) / (2 * h)
            cols[:, j] = _vee(dL @ L.T)
    return L, cols @ ((np.eye(3) - np.outer(uh, uh)) / n)


def pose_jacobian(res, measured, nominal, *, weights=None, up=None) -> np.ndarray:
    """(7, 6N [+ 3]) Jacobian of the pose (t, w, s) of the fit ``res`` to its inputs.

    res      : the FitResult bestfit.fit returned for these inputs
    measured : (N, 3) mm station frame, nominal (N, 3) mm target frame, as given to the fit
    weights  : as given to the fit (default 1)
    up       : the up vector given to the fit, or None; with it 3 more columns (d/d up)
    """
    a = np.asarray(measured, dtype=float).reshape(-1, 3)
    b = np.asarray(nominal, dtype=float).reshape(-1, 3)
    N = len(a)
    w_all = np.ones(N) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    used = np.asarray(res.used, dtype=bool)
    T = res.transform
    R, t, s = T.R, T.t, T.scale
    free = set(res.free)
    if up is not None:
        u = np.asarray(up, dtype=float).reshape(3)
        L, Omega = _level_rotation_derivative(u)
        R_e = R @ L.T  # the rotation about z the levelled fit solved for
        free -= {"rx", "ry"}
    else:
        L, Omega, R_e = np.eye(3), None, R
    ap = a[used] @ L.T
    bu, wu = b[used], w_all[used]
    angles = tuple(x for x in ("rx", "ry", "rz") if x in free)
    D1, D2 = _rotation_chart(R_e, angles) if angles else (np.zeros((0, 3, 3)), np.zeros((0, 0, 3, 3)))
    ti = [c for c in range(3) if "t" + "xyz"[c] in free]
    nt, nr, ns = len(ti), len(D1), int("s" in free)
    k = nt + nr + ns

    n = len(ap)
    r = s * ap @ R_e.T + t - bu  # residuals (n, 3)
    J = np.zeros((n, 3, k))  # dy_i/dp
    for j, c in enumerate(ti):
        J[:, c, j] = 1.0
    if nr:
        J[:, :, nt:nt + nr] = s * np.einsum("kab,nb->nak", D1, ap)
    if ns:
        J[:, :, k - 1] = ap @ R_e.T
    M = (wu[:, None] * r).T @ ap  # sum w r a'^T: the residual terms reduce to traces with it
    H = np.einsum("n,nak,nal->kl", wu, J, J)
    if nr:
        H[nt:nt + nr, nt:nt + nr] += s * np.einsum("jkab,ab->jk", D2, M)
        if ns:
            cr = np.einsum("kab,ab->k", D1, M)
            H[nt:nt + nr, k - 1] += cr
            H[k - 1, nt:nt + nr] += cr
    # dg/da'_i (n, k, 3) and dg/db_i (n, k, 3), the common factor 2 of F dropped from all
    Ga = np.einsum("nak,ab->nkb", J, s * R_e)
    if nr:
        Ga[:, nt:nt + nr, :] += s * np.einsum("na,kab->nkb", r, D1)
    if ns:
        Ga[:, k - 1, :] += r @ R_e
    Ga *= wu[:, None, None]
    Gb = -wu[:, None, None] * np.transpose(J, (0, 2, 1))
    Hinv = np.linalg.inv(H) if k else np.zeros((0, 0))
    dpa = -np.einsum("kl,nlb->nkb", Hinv, Ga)  # dp/da'_i
    dpb = -np.einsum("kl,nlb->nkb", Hinv, Gb)

    # the pose rows from the chart's parameters: t, w (dR R^T = [w]x), s
    P = np.zeros((7, k))
    for j, c in enumerate(ti):
        P[c, j] = 1.0
    for j in range(nr):
        P[3:6, nt + j] = _vee(D1[j] @ R_e.T)
    if ns:
        P[6, k - 1] = 1.0
    out = np.zeros((7, 6 * N + (3 if up is not None else 0)))
    idx = np.flatnonzero(used)
    cols_a = (3 * idx[:, None] + np.arange(3)).reshape(-1)
    dA = np.einsum("pk,nkb,bc->pnc", P, dpa, L).reshape(7, -1)  # da'_i = L da_i
    out[:, cols_a] = dA
    out[:, 3 * N + cols_a] = np.einsum("pk,nkb->pnb", P, dpb).reshape(7, -1)
    if up is not None:
        # da'_i/du = [Omega du]x a'_i = -[a'_i]x Omega; the rotation also turns with L: R_e Omega
        dpu = -np.einsum("nkb,nbc->kc", dpa, skew(ap)) @ Omega
        out[:, 6 * N:] = P @ dpu
        out[3:6, 6 * N:] += R_e @ Omega
    return out
