"""The demo: a station inside the seed's hall, located on the outer ERS points.

A simulated Leica AT901-class tracker inside the structure measures ERS1-ERS4 (the seed's
table 1) through the openings, is located by best fit, then measures the inner ERS points;
their assembly coordinates are compared with the truth (the seed's table 2 values).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal import seedhall
from fieldcal.core.bestfit import FitResult, fit
from fieldcal.core.containment import Containment, check
from fieldcal.core.tolerance import Tolerance
from fieldcal.core.transforms import Transform
from fieldcal.core.uncertainty import AT901, TrackerNoise, simulate_readings

# Where the demo puts the inside tracker: centre of the hull, 1.2 m below the inner ERS,
# rotated 37 degrees about z and slightly off level (the fit does not assume a level).
STATION_POSITION_MM = (4000.0, 150.0, 3300.0)
STATION_EULER_ZXY_RAD = (np.radians(37.0), np.radians(0.02), np.radians(-0.015))


@dataclass(frozen=True)
class DemoResult:
    fit: FitResult
    truth_T: Transform
    inner_measured: dict[str, np.ndarray]  # assembly frame, mm, mean of rounds
    inner_truth: dict[str, np.ndarray]
    containment: list[Containment]
    rounds: int
    seed: int
    noise: TrackerNoise


def run_demo(seed: int = 2017, rounds: int = 3, noise: TrackerNoise = AT901) -> DemoResult:
    rng = np.random.default_rng(seed)
    T_assembly_from_station = Transform.from_euler("ZXY", STATION_EULER_ZXY_RAD, STATION_POSITION_MM)
    T_station_from_assembly = T_assembly_from_station.inverse()
    outer_names = list(seedhall.OUTER_ERS_MM)
    outer_nominal = np.array([seedhall.OUTER_ERS_MM[n] for n in outer_names])
    outer_measured = simulate_readings(T_station_from_assembly.apply(outer_nominal), noise, rng)
    result = fit(
        outer_names,
        outer_measured,
        outer_nominal,
        tolerance=Tolerance(rms_mm=0.05, max_mm=0.10),
    )
    inner_names = list(seedhall.INNER_ERS_MM)
    inner_truth = np.array([seedhall.INNER_ERS_MM[n] for n in inner_names])
    inner_station = T_station_from_assembly.apply(inner_truth)
    samples = np.stack([simulate_readings(inner_station, noise, rng) for _ in range(rounds)])
    inner_assembly = result.transform.apply(samples.mean(axis=0))
    containment = check(outer_names, outer_nominal, inner_names, inner_assembly)
    return DemoResult(
        fit=result,
        truth_T=T_assembly_from_station,
        inner_measured=dict(zip(inner_names, inner_assembly)),
        inner_truth=dict(zip(inner_names, inner_truth)),
        containment=containment,
        rounds=rounds,
        seed=seed,
        noise=noise,
    )
