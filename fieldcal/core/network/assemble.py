"""A core Network assembled from per-station shots: the covariance of each shot's (Hz, V, D)
and each station's kind from its level (docs/network.md). Shared by ``fieldcal adjust``
(network.yaml) and the ``adjust`` recipe step. Lengths mm, angles rad.
"""

from __future__ import annotations

import numpy as np

from fieldcal.core.instrument import is_unknown
from fieldcal.core.network.model import LEVEL_OBSERVED, LEVELLED, SIX_DOF, StationSpec, hvd_jacobian, to_hvd
from fieldcal.core.network.problem import Datum, Distances, Network, Shots
from fieldcal.errors import InputError


def shot_covariance(station: str, names, xyz, sigma, model, wh, context: str) -> np.ndarray:
    """(n, 3, 3) covariance of the shots' (Hz, V, D) from station-frame xyz (mm): the export's
    sigmas propagated through the inversion where given, else the instrument model."""
    hvd = to_hvd(xyz)
    if np.any(hvd[:, 2] <= 0):
        bad = int(np.flatnonzero(hvd[:, 2] <= 0)[0])
        raise InputError(f"station {station}: point {names[bad]} is at the station (distance 0)",
                         context=wh[bad] if wh else context)
    cov = np.zeros((len(names), 3, 3))
    has = np.zeros(len(names), bool)
    if sigma is not None:
        sigma = np.asarray(sigma, float)
        has = np.all(np.isfinite(sigma), axis=1) & np.all(sigma > 0, axis=1)
        if has.any():
            Jh = hvd_jacobian(xyz[has])
            C = np.zeros((int(has.sum()), 3, 3))
            C[:, [0, 1, 2], [0, 1, 2]] = sigma[has] ** 2
            cov[has] = Jh @ C @ np.transpose(Jh, (0, 2, 1))
    if not has.all():
        if is_unknown(model) or model.is_zero():
            label = getattr(model, "name", None)
            raise InputError(f"station {station}: no uncertainty is stated for instrument "
                             f"{label!r} and the export has no sigmas", context=context,
                             hint="give a shipped model (leica-at500) or the sigma_* keys")
        s_hz, s_v, s_d = model.sigmas(hvd[~has, 2], hvd[~has, 1])
        cov[~has, 0, 0], cov[~has, 1, 1], cov[~has, 2, 2] = s_hz ** 2, s_v ** 2, s_d ** 2
    return cov


def station_spec(name: str, up, model, range_scale: bool = False) -> StationSpec:
    """A station's kind from its level: None -> 6-DOF; a reading -> levelled, or level-observed
    when the instrument states a level sigma; ``"levelled"`` -> levelled on its own z axis."""
    label = getattr(model, "name", None) or "instrument"
    if isinstance(up, str):
        return StationSpec(name, LEVELLED, np.array([0.0, 0.0, 1.0]), 0.0, range_scale, label)
    if up is None:
        return StationSpec(name, SIX_DOF, None, 0.0, range_scale, label)
    up = np.asarray(up, float)
    up = up / np.linalg.norm(up)
    s_level = 0.0 if is_unknown(model) else model.sigma_level_rad
    if s_level > 0:
        return StationSpec(name, LEVEL_OBSERVED, up, s_level, range_scale, label)
    return StationSpec(name, LEVELLED, up, 0.0, range_scale, label)


def network_of(name: str, stations: list, datum: Datum, context: str = "") -> Network:
    """A core Network from per-station (StationSpec, names, xyz (n, 3) mm, cov (n, 3, 3), where)."""
    index: dict = {}
    st_idx, pts, xyz_all, cov_all, where_all = [], [], [], [], []
    for k, (_, names, xyz, cov, wh) in enumerate(stations):
        for n in names:
            if n not in index:
                index[n] = len(index)
            pts.append(index[n])
        st_idx += [k] * len(names)
        xyz_all.append(np.asarray(xyz, float).reshape(-1, 3))
        cov_all.append(cov)
        where_all += list(wh)
    xyz = np.concatenate(xyz_all)
    shots = Shots(np.array(st_idx, int), np.array(pts, int), to_hvd(xyz), np.concatenate(cov_all), xyz, where_all)
    return Network(name, list(index), [s[0] for s in stations], shots, Distances.empty(), datum, context=context)
