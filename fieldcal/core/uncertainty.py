"""Uncertainty of a tracker observation (docs/methods.md §10) and simulated readings.

Standard uncertainties per reading: ``u_D = a_D + b_D * D`` and
``u_Hz = u_V = a_ang + b_ang / D`` (D in mm, angles in rad).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.core.transforms import rotation_about


@dataclass(frozen=True)
class TrackerNoise:
    """Standard uncertainties of one spherical reading.

    a_d_mm, b_d (mm per mm): distance; a_ang_rad, b_ang_mm_rad: angles.
    """

    a_d_mm: float
    b_d: float
    a_ang_rad: float
    b_ang_mm_rad: float
    name: str = ""

    def sigma_d(self, d_mm):
        return self.a_d_mm + self.b_d * np.asarray(d_mm, dtype=float)

    def sigma_ang(self, d_mm):
        return self.a_ang_rad + self.b_ang_mm_rad / np.asarray(d_mm, dtype=float)


# Leica AT901 class: MPE +/-(15 um + 6 um/m) transverse, ADM about +/-10 um;
# standard uncertainty = MPE / 2 (docs/methods.md §10).
AT901 = TrackerNoise(a_d_mm=0.005, b_d=0.4e-6, a_ang_rad=3.0e-6, b_ang_mm_rad=7.5e-3, name="Leica AT901 class")
PERFECT = TrackerNoise(0.0, 0.0, 0.0, 0.0, name="noise-free")


def to_spherical(xyz):
    """(N, 3) mm -> (N, 3) Hz (ccw from +x), V (zenith), D; rad, rad, mm."""
    p = np.asarray(xyz, dtype=float).reshape(-1, 3)
    d = np.linalg.norm(p, axis=1)
    hz = np.arctan2(p[:, 1], p[:, 0])
    v = np.arccos(np.clip(p[:, 2] / np.where(d > 0, d, 1.0), -1.0, 1.0))
    return np.column_stack([hz, v, d])


def from_spherical(hvd):
    """(N, 3) Hz (ccw), V (zenith), D -> (N, 3) mm; docs/methods.md §2."""
    s = np.asarray(hvd, dtype=float).reshape(-1, 3)
    hz, v, d = s[:, 0], s[:, 1], s[:, 2]
    return np.column_stack([d * np.sin(v) * np.cos(hz), d * np.sin(v) * np.sin(hz), d * np.cos(v)])


def simulate_readings(xyz_station, noise: TrackerNoise, rng: np.random.Generator):
    """Noisy observations of true points (station frame, mm) under the spherical model."""
    s = to_spherical(xyz_station)
    d = s[:, 2]
    sa = noise.sigma_ang(d)
    s_noisy = s + rng.standard_normal(s.shape) * np.column_stack([sa, sa, noise.sigma_d(d)])
    return from_spherical(s_noisy)


def draw_readings(xyz_station, model, rng: np.random.Generator):
    """Noisy observations of true points (station frame, mm) drawn from an instrument model
    (fieldcal.core.instrument): independent normal errors on Hz, V and D with the model's
    sigmas at each point's range and zenith angle (docs/uncertainty.md)."""
    s = to_spherical(xyz_station)
    s_hz, s_v, s_d = model.sigmas(s[:, 2], s[:, 1])
    sig = np.column_stack([np.broadcast_to(s_hz, len(s)), np.broadcast_to(s_v, len(s)),
                           np.broadcast_to(s_d, len(s))])
    return from_spherical(s + rng.standard_normal(s.shape) * sig)


def draw_level(up, model, rng: np.random.Generator):
    """A level reading of the true unit ``up`` with two independent tilt errors of
    ``model.sigma_level_rad`` about axes perpendicular to it (docs/uncertainty.md)."""
    u = np.asarray(up, dtype=float).reshape(3)
    u = u / np.linalg.norm(u)
    s = float(model.sigma_level_rad)
    if s == 0:
        return u
    e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    w = s * rng.standard_normal(2)
    # rotate u by the small rotation vector w0 e1 + w1 e2 (exact, not linearised)

    axis = w[0] * e1 + w[1] * e2
    ang = float(np.linalg.norm(axis))
    return u if ang == 0 else rotation_about(axis / ang, ang) @ u
