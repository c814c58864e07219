"""The chain blocks of fieldcal.core.chains by central differences of the very functions a step
evaluates (the best fit, the level frame): the reference the closed forms are tested against
(tests/test_chains_analytic.py). Same inputs, outputs and source layout as the closed forms;
a run does not use them (each difference is a best fit: about 2,400 fits for a demo campaign).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from fieldcal.core.bestfit import fit
from fieldcal.core.chains import Linear, _rotvec, jacobian, propagate, split, stack
from fieldcal.core.frames import frame_from_level_and_points


def level_frame_points_fd(up: Linear, tb1: Linear, tb2: Linear, points: Sequence[Linear], origin) -> list[Linear]:
    origin = np.asarray(origin, dtype=float)
    n = len(points)

    def fn(x):
        fr = frame_from_level_and_points(x[0:3], x[3:6], x[6:9], origin)
        return fr.transform.apply(x[9:].reshape(n, 3)).reshape(-1)

    return split(propagate(fn, stack([up, tb1, tb2, *points])))


def pose_jacobian_fd(names, measured, nominal, up=None, **fit_kw) -> np.ndarray:
    """(7, 6N [+ 3]) d(t, w, s)/d(measured, nominal[, up]), w the rotation vector of R R0^T."""
    n = len(measured)
    R0 = {}

    def pose(x):
        u = x[6 * n:] if up is not None else None
        T = fit(names, x[:3 * n].reshape(n, 3), x[3 * n:6 * n].reshape(n, 3), up=u, **fit_kw).transform
        if "R" not in R0:
            R0["R"] = T.R.copy()
        return np.concatenate([T.t, _rotvec(T.R @ R0["R"].T), [T.scale]])

    x = np.concatenate([np.asarray(measured, float).reshape(-1), np.asarray(nominal, float).reshape(-1)]
                       + ([np.asarray(up, float).reshape(3)] if up is not None else []))
    pose(x)
    return jacobian(pose, x)


def fitted_points_fd(measured: Sequence[Linear], nominal: Sequence[Linear], targets: Sequence[Linear],
                     names: Sequence[str], up: Linear | None = None, **fit_kw) -> tuple[list[Linear], Linear]:
    n, m = len(measured), len(targets)
    inp = stack([*measured, *nominal, *targets] + ([up] if up is not None else []))
    x = inp.value
    k_t = 6 * n
    cols_fit = np.r_[0:k_t, k_t + 3 * m:len(x)]
    xf = x[cols_fit]
    Jp = pose_jacobian_fd(list(names), xf[:3 * n].reshape(n, 3), xf[3 * n:6 * n].reshape(n, 3),
                          up=xf[6 * n:] if up is not None else None, **fit_kw)
    T = fit(list(names), xf[:3 * n].reshape(n, 3), xf[3 * n:6 * n].reshape(n, 3),
            up=xf[6 * n:] if up is not None else None, **fit_kw).transform
    tg = x[k_t:k_t + 3 * m].reshape(m, 3)
    J = np.zeros((3 * m + 6, len(x)))
    sR = T.scale * T.R
    for i in range(m):
        q = sR @ tg[i]
        skew = np.array([[0.0, -q[2], q[1]], [q[2], 0.0, -q[0]], [-q[1], q[0], 0.0]])
        J[3 * i:3 * i + 3, cols_fit] = Jp[0:3] - skew @ Jp[3:6] + np.outer(T.R @ tg[i], Jp[6])
        J[3 * i:3 * i + 3, k_t + 3 * i:k_t + 3 * i + 3] = sR
    J[3 * m:, cols_fit] = Jp[:6]
    out = inp.linear_map(J, value=np.concatenate([T.apply(tg).reshape(-1), T.t, np.zeros(3)]))
    return split(out.part(range(3 * m))) if m else [], out.part(range(3 * m, 3 * m + 6))


def fit_residuals_fd(measured: Sequence[Linear], nominal: Sequence[Linear], names: Sequence[str],
                     up: Linear | None = None, **fit_kw) -> Linear:
    n3 = 3 * len(measured)

    def fn(x):
        u = x[2 * n3:] if up is not None else None
        return fit(names, x[:n3].reshape(-1, 3), x[n3:2 * n3].reshape(-1, 3), up=u, **fit_kw).residuals.reshape(-1)

    return propagate(fn, stack([*measured, *nominal] + ([up] if up is not None else [])))


def fitted_direction_fd(measured: Sequence[Linear], nominal: Sequence[Linear], direction: Linear,
                        names: Sequence[str], **fit_kw) -> Linear:
    n3 = 3 * len(measured)

    def fn(x):
        R = fit(names, x[:n3].reshape(-1, 3), x[n3:2 * n3].reshape(-1, 3), **fit_kw).transform.R
        return R @ (x[2 * n3:] / np.linalg.norm(x[2 * n3:]))

    return propagate(fn, stack([*measured, *nominal, direction]))
