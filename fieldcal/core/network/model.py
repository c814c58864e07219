"""The observation model of a tracker network and its Jacobians (docs/network.md, "Model").

Station i: position c_i (mm) and rotation R_i (station frame -> network frame). A point p_j:

    u = R_i^T (p_j - c_i),  rho = |(ux, uy)|
    Hz = atan2(uy, ux)  (counter-clockwise from the station x axis), V = atan2(rho, uz) (zenith),
    D = (1 + m_i) |u|   (m_i an optional range scale)

Station parameters (columns of the reduced system, in this order): dc (3, mm), the rotation
update (3 rad for a 6-DOF station, R <- R Exp(delta); 1 rad for a levelled station,
R = Rz(theta) R_lev), and the range scale m (1, dimensionless) when it is estimated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SIX_DOF = "6dof"             # position and a free rotation
LEVELLED = "levelled"        # position and the rotation about the up axis (level held exactly)
LEVEL_OBSERVED = "level-observed"  # 6-DOF with the level reading as a weighted pseudo-observation
KINDS = (SIX_DOF, LEVELLED, LEVEL_OBSERVED)


@dataclass
class StationSpec:
    """One station as the adjustment sees it.

    up_station : the level reading, gravity-up in the station frame (unit 3-vector), or None
    sigma_level_rad : standard uncertainty of the level reading per axis (level-observed)
    """

    name: str
    kind: str = SIX_DOF
    up_station: np.ndarray | None = None
    sigma_level_rad: float = 0.0
    range_scale: bool = False
    instrument: str = ""          # a label for variance components (the instrument model's name)

    @property
    def n_rot(self) -> int:
        return 1 if self.kind == LEVELLED else 3

    @property
    def width(self) -> int:
        return 3 + self.n_rot + (1 if self.range_scale else 0)


def skew(v) -> np.ndarray:
    """[v]x for (..., 3) vectors: (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def exp_so3(w) -> np.ndarray:
    """Rodrigues: the rotation matrix of the rotation vector w (rad)."""
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    K = skew(w)
    if th < 1e-12:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * K @ K


def rot_z(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def orthonormalise(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    out = u @ vt
    if np.linalg.det(out) < 0:
        u[:, -1] *= -1
        out = u @ vt
    return out


@dataclass
class State:
    """Current estimate: points (n, 3) mm, stations c (m, 3) mm, R (m, 3, 3), theta, R_lev, scale."""

    points: np.ndarray
    c: np.ndarray
    R: np.ndarray
    theta: np.ndarray
    R_lev: np.ndarray
    scale: np.ndarray
    specs: list = field(repr=False, default_factory=list)

    def copy(self) -> State:
        return State(self.points.copy(), self.c.copy(), self.R.copy(), self.theta.copy(), self.R_lev.copy(),
                     self.scale.copy(), self.specs)

    def set_levelled(self, i: int) -> None:
        self.R[i] = rot_z(self.theta[i]) @ self.R_lev[i]


def to_hvd(u: np.ndarray) -> np.ndarray:
    """(n, 3) station-frame vectors (mm) -> Hz (ccw), V (zenith), |u|: rad, rad, mm."""
    rho = np.hypot(u[:, 0], u[:, 1])
    return np.column_stack([np.arctan2(u[:, 1], u[:, 0]), np.arctan2(rho, u[:, 2]), np.linalg.norm(u, axis=1)])


def hvd_jacobian(u: np.ndarray) -> np.ndarray:
    """d(Hz, V, |u|)/du, (n, 3, 3)."""
    ux, uy, uz = u[:, 0], u[:, 1], u[:, 2]
    rho2 = ux * ux + uy * uy
    rho = np.sqrt(rho2)
    d2 = rho2 + uz * uz
    d = np.sqrt(d2)
    J = np.zeros((len(u), 3, 3))
    J[:, 0, 0], J[:, 0, 1] = -uy / rho2, ux / rho2
    J[:, 1, 0], J[:, 1, 1], J[:, 1, 2] = ux * uz / (rho * d2), uy * uz / (rho * d2), -rho / d2
    J[:, 2] = u / d[:, None]
    return J


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles to (-pi, pi]."""
    return -((-a + np.pi) % (2 * np.pi) - np.pi)


def shot_model(state: State, st: np.ndarray, pt: np.ndarray, obs_hvd: np.ndarray, rot_kind: np.ndarray,
               has_scale: np.ndarray):
    """Misclosures and Jacobians of shots (observed - computed).

    st, pt : (n,) station and point indices;  obs_hvd : (n, 3) rad, rad, mm
    rot_kind : (m,) 1 for levelled stations, 3 otherwise; has_scale : (m,) bool
    Returns l (n, 3), J_point (n, 3, 3), J_station (n, 3, 7) [dc(3), rotation (3 or 1, padded), m].
    """
    R = state.R[st]
    w = state.points[pt] - state.c[st]
    u = np.einsum("nji,nj->ni", R, w)          # R^T w
    m = state.scale[st]
    calc = to_hvd(u)
    calc[:, 2] *= 1.0 + m
    l = obs_hvd - calc
    l[:, 0] = wrap(l[:, 0])
    Jh = hvd_jacobian(u)
    Jh[:, 2] *= (1.0 + m)[:, None]
    Rt = np.transpose(R, (0, 2, 1))
    Jp = Jh @ Rt
    Js = np.zeros((len(st), 3, 7))
    Js[:, :, 0:3] = -Jp
    six = rot_kind[st] == 3
    if six.any():
        Js[six, :, 3:6] = Jh[six] @ skew(u[six])
    lev = ~six
    if lev.any():
        # u = R_lev^T Rz(theta)^T w: du/dtheta = -R_lev^T [e_z]x Rz^T w
        Rl = state.R_lev[st[lev]]
        wz = np.einsum("nji,nj->ni", R[lev], w[lev])            # R^T w = u
        v = np.einsum("nij,nj->ni", Rl, wz)                      # Rz^T w = R_lev u
        dv = np.column_stack([v[:, 1], -v[:, 0], np.zeros(len(v))])   # -[e_z]x v
        du = np.einsum("nji,nj->ni", Rl, dv)
        Js[lev, :, 3] = np.einsum("nij,nj->ni", Jh[lev], du)
    sc = has_scale[st]
    if sc.any():
        col = np.where(rot_kind[st[sc]] == 3, 6, 4)
        Js[np.flatnonzero(sc), 2, col] = np.linalg.norm(u[sc], axis=1)
    return l, Jp, Js


def level_model(state: State, i: int, spec: StationSpec):
    """Level pseudo-observation of a level-observed station: x, y of R u_station are 0.

    Returns l (2,), J (2, 3) with respect to the rotation update delta.
    """
    g = state.R[i] @ spec.up_station
    J = -(state.R[i] @ skew(spec.up_station))
    return -g[:2], J[:2]


def apply_station_step(state: State, i: int, spec: StationSpec, step: np.ndarray) -> None:
    state.c[i] += step[0:3]
    if spec.kind == LEVELLED:
        state.theta[i] += step[3]
        state.set_levelled(i)
    else:
        state.R[i] = orthonormalise(state.R[i] @ exp_so3(step[3:6]))
    if spec.range_scale:
        state.scale[i] += step[-1]
