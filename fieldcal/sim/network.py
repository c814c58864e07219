"""Simulated tracker networks with a known truth (tests, benchmark, README example).

Stations stand on a grid in a hall at instrument height; every point is shot (Hz, V, D) by its
``per_point`` nearest stations with the noise of an instrument model (docs/network.md).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from fieldcal.core.instrument import SHIPPED_MODELS, InstrumentModel
from fieldcal.core.network import LEVEL_OBSERVED, LEVELLED, SIX_DOF, Datum, Distances, Network, Shots, StationSpec
from fieldcal.core.network.model import exp_so3, hvd_jacobian, rot_z, to_hvd
from fieldcal.core.uncertainty import from_spherical


@dataclass
class Truth:
    points: np.ndarray      # (n, 3) mm, network frame
    c: np.ndarray           # (m, 3) mm
    R: np.ndarray           # (m, 3, 3) station -> network
    clean_hvd: np.ndarray   # (n_shots, 3) noise-free observations


def simulate_network(n_stations: int = 5, n_points: int = 50, per_point: int | None = None, seed: int = 1,
                     model: InstrumentModel | None = None, kind: str = LEVELLED, hall_mm=(40000.0, 20000.0, 4000.0),
                     tilt_rad: float = 2e-4, sigma_level_rad: float = 0.0, distances: int = 0,
                     sigma_dist_mm: float = 0.01, range_scale: bool = False):
    """(Network with a free datum over all points, Truth)."""
    rng = np.random.default_rng(seed)
    model = model or SHIPPED_MODELS["leica-at500"]
    L, W, H = hall_mm
    pts = rng.uniform([0, 0, 0], [L, W, H], size=(n_points, 3))
    nx = int(np.ceil(np.sqrt(n_stations * L / W)))
    ny = int(np.ceil(n_stations / nx))
    grid = [((i + 0.5) * L / nx, (j + 0.5) * W / ny) for j in range(ny) for i in range(nx)][:n_stations]
    c = np.array([[x + rng.normal(0, 300), y + rng.normal(0, 300), 1500.0 + rng.normal(0, 100)] for x, y in grid])
    R = np.zeros((n_stations, 3, 3))
    specs = []
    for i in range(n_stations):
        Rz = rot_z(rng.uniform(-np.pi, np.pi))
        if kind == LEVELLED:
            R[i] = Rz
            specs.append(StationSpec(f"ST{i + 1}", LEVELLED, np.array([0.0, 0.0, 1.0]), 0.0, range_scale, model.name))
        else:
            tilt = exp_so3(np.r_[rng.normal(0, tilt_rad, 2), 0.0])
            R[i] = Rz @ tilt
            up = R[i].T @ np.array([0.0, 0.0, 1.0])          # gravity-up in the station frame
            if kind == LEVEL_OBSERVED:
                read = up + np.r_[rng.normal(0, sigma_level_rad, 2), 0.0]
                specs.append(StationSpec(f"ST{i + 1}", LEVEL_OBSERVED, read / np.linalg.norm(read), sigma_level_rad,
                                         range_scale, model.name))
            else:
                specs.append(StationSpec(f"ST{i + 1}", SIX_DOF, None, 0.0, range_scale, model.name))
    per_point = per_point or n_stations
    st, pt = [], []
    for j in range(n_points):
        near = np.argsort(np.linalg.norm(c[:, :2] - pts[j, :2], axis=1))[:per_point]
        st += near.tolist()
        pt += [j] * len(near)
    st, pt = np.array(st), np.array(pt)
    order = np.lexsort((pt, st))
    st, pt = st[order], pt[order]
    u = np.einsum("nji,nj->ni", R[st], pts[pt] - c[st])
    clean = to_hvd(u)
    s_hz, s_v, s_d = model.sigmas(clean[:, 2], clean[:, 1])
    sig = np.column_stack([s_hz, s_v, s_d])
    hvd = clean + rng.standard_normal(clean.shape) * sig
    cov = np.zeros((len(st), 3, 3))
    cov[:, [0, 1, 2], [0, 1, 2]] = sig ** 2
    xyz = from_spherical(hvd)
    names = [f"P{j + 1:04d}" for j in range(n_points)]
    shots = Shots(st, pt, hvd, cov, xyz, [f"sim:{specs[a].name}:{names[b]}" for a, b in zip(st, pt)])
    dist = Distances.empty()
    if distances:
        i = rng.choice(n_points, distances)
        j = (i + 1 + rng.choice(n_points - 1, distances)) % n_points
        dd = np.linalg.norm(pts[i] - pts[j], axis=1) + rng.normal(0, sigma_dist_mm, distances)
        dist = Distances(i, j, dd, np.full(distances, sigma_dist_mm), [f"sim:bar{k + 1}" for k in range(distances)])
    net = Network("SIM", names, specs, shots, dist, Datum("free", None))
    return net, Truth(pts, c, R, clean)


def cartesian_cov(hvd: np.ndarray, cov_hvd: np.ndarray) -> np.ndarray:
    """Covariance of the station-frame xyz of shots with (Hz, V, D) covariance (for tests)."""
    xyz = from_spherical(hvd)
    J = np.linalg.inv(hvd_jacobian(xyz))
    return J @ cov_hvd @ np.transpose(J, (0, 2, 1))


def write_example(folder, seed: int = 4, n_stations: int = 4, n_points: int = 12) -> list[str]:
    """A small levelled network as exports + network.yaml (templates/network is made by this).

    ST1, ST2: spherical readings (name,hz,v,d; gon, ccw, zenith, metres); the others Cartesian
    station-frame tables (name,x,y,z in mm); one scale bar table (from,to,distance,sigma in mm).
    """

    net, truth = simulate_network(n_stations, n_points, seed=seed, hall_mm=(16000.0, 8000.0, 3000.0), distances=2,
                                  sigma_dist_mm=0.005)
    os.makedirs(folder, exist_ok=True)
    names = [f"P{j + 1:02d}" for j in range(n_points)]
    written = []
    for i, spec in enumerate(net.stations):
        sel = np.flatnonzero(net.shots.station == i)
        path = os.path.join(folder, f"{spec.name.lower()}.csv")
        with open(path, "w", encoding="utf-8") as fh:
            if i < 2:
                fh.write("name,hz,v,d\n")
                for k in sel:
                    hz, v, d = net.shots.hvd[k]
                    fh.write(f"{names[net.shots.point[k]]},{(hz * 200 / np.pi) % 400:.8f},{v * 200 / np.pi:.8f},"
                             f"{d / 1000:.8f}\n")
            else:
                fh.write("name,x,y,z\n")
                for k in sel:
                    x, y, z = net.shots.xyz[k]
                    fh.write(f"{names[net.shots.point[k]]},{x:.5f},{y:.5f},{z:.5f}\n")
        written.append(path)
    path = os.path.join(folder, "scalebars.csv")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("from,to,distance,sigma\n")
        for a, b, d, s in zip(net.distances.i, net.distances.j, net.distances.d_mm, net.distances.sigma_mm):
            fh.write(f"{names[a]},{names[b]},{d:.5f},{s}\n")
    written.append(path)
    lines = ["# fieldcal network adjustment: fieldcal adjust network.yaml   (docs/network.md)",
             "# Simulated: 4 levelled Leica AT500-class stations measuring 12 points, one scale bar table.",
             "network: EXAMPLE-4",
             "instrument: {model: leica-at500}     # or sigma_hz_arcsec, sigma_v_arcsec, sigma_transverse_mm, ...",
             "stations:"]
    for i, spec in enumerate(net.stations):
        lines.append(f"  {spec.name}:")
        lines.append(f"    exports: [{spec.name.lower()}.csv]")
        if i < 2:
            lines.append("    format: spherical")
            lines.append("    angles: gon")
            lines.append("    hz: ccw")
            lines.append("    vertical: zenith")
            lines.append("    units: m")
        else:
            lines.append("    format: csv")
            lines.append("    units: mm")
        lines.append("    levelled: true")
    lines += ["datum:", "  free: [P01, P02, P03, P04]        # or free: all | fixed: nominals.csv | station: ST1",
              "distances: [scalebars.csv]", ""]
    path = os.path.join(folder, "network.yaml")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines))
    written.append(path)
    return written
