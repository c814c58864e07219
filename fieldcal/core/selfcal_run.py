"""A self-calibration with its propagated uncertainties: the one workflow that both the
``fieldcal selfcal`` command (fieldcal/app/multilat.py) and the ``selfcal`` recipe step use
(docs/methods.md §8). Lengths in mm, variances in mm^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.core import propagation as pr
from fieldcal.core import selfcal as sc
from fieldcal.errors import GeometryError, InputError

PROPAGATIONS = ("sequential", "rigorous", "both")
PROPAGATION_LABEL = {
    "sequential": "sequential (paper eq. 5, intermediate unknowns treated as independent)",
    "rigorous": "rigorous (first order, full Jacobian, correlations kept)",
    "monte_carlo": "monte_carlo (GUM Supplement 1)",
}


def rng_of(seed: int | None):
    """A PCG64 generator and the seed it was made from (drawn and recorded if not given)."""
    if seed is None:
        seed = int(np.random.SeedSequence().entropy % (2**63))
    return np.random.default_rng(seed), seed


def check_propagation(propagation: str) -> None:
    if propagation not in PROPAGATIONS:
        raise InputError(f"--propagation must be sequential, rigorous or both, got {propagation!r}",
                         context="--propagation")


def residual_labels(obs: sc.DistanceObservations) -> list[str]:
    """One label per distance, ``M1-M2``; a repeated pair gets ``#2``, ``#3`` ..."""
    labels, count = [], {}
    for k in range(len(obs.d)):
        lab = obs.pair_label(k)
        count[lab] = count.get(lab, 0) + 1
        labels.append(lab if count[lab] == 1 else f"{lab}#{count[lab]}")
    return labels


@dataclass(frozen=True)
class SelfCalRun:
    """A self-calibration with its propagated uncertainties."""

    observations: sc.DistanceObservations
    result: sc.SelfCalResult
    summaries: dict              # propagation method -> Summary
    monte_carlo: object | None   # MonteCarloResult
    seed: int | None
    warnings: tuple[str, ...]
    sigma_d: float               # mm, for distances without their own sigma
    mc_workers: int = 1          # processes the 4-station Monte Carlo was split across
    software: str = ""           # the program and version that made it (set by the caller)

    @property
    def residuals(self) -> dict:
        """Computed - observed distance, mm, by pair label."""
        return dict(zip(residual_labels(self.observations), map(float, self.result.residuals)))

    @property
    def inner_trace(self) -> float:
        return float(np.trace(self.result.free_covariance))

    def to_json(self, free_network: bool = False) -> dict:
        """The ``fieldcal selfcal --json`` object."""
        obs, result, summaries, mcres = self.observations, self.result, self.summaries, self.monte_carlo
        out = {
            "stations": {nm: result.coordinates[k] for k, nm in enumerate(obs.names)},
            "sigma": {m: {nm: s.sigma[k] for k, nm in enumerate(obs.names) if k > 0}
                      for m, s in summaries.items()},
            "variance_sum": {m: s.variance_sum for m, s in summaries.items()},
            "inner_constraint_trace": self.inner_trace,
            "residuals": self.residuals,
            "propagation": {m: PROPAGATION_LABEL[m] for m in summaries},
            "method": result.method, "dof": result.dof, "s0": result.s0,
            "sigma_d_default_mm": self.sigma_d, "units": "mm",
            "covariance": {"order": [f"{nm}.{ax}" for nm in obs.names for ax in "xyz"],
                           "matrix_mm2": result.covariance, "propagation": "rigorous"},
            "warnings": list(self.warnings), "software": self.software,
        }
        if mcres is not None:
            out["monte_carlo_info"] = {"trials": mcres.n, "valid": mcres.n_valid, "seed": self.seed,
                                       "generator": mcres.generator, "workers": self.mc_workers}
            out["inner_constraint_trace_monte_carlo"] = summaries["monte_carlo"].inner_trace
        if free_network:
            fs = np.sqrt(np.clip(np.diag(result.free_covariance), 0, None)).reshape(-1, 3)
            out["free_network"] = {"stations": {nm: result.free_coordinates[k] for k, nm in enumerate(obs.names)},
                                   "sigma": {nm: fs[k] for k, nm in enumerate(obs.names)},
                                   "trace": self.inner_trace}
        return out


def self_calibrate(records, *, sigma_d: float, propagation: str = "both", order=None, mc: int = 0,
                   seed: int | None = None, context: str | None = None, mc_workers: int = 1) -> SelfCalRun:
    """Self-calibrate the stations of ``records`` (from, to, distance mm[, sigma mm]); datum 3-2-1.

    ``propagation``: sequential (paper eq. 5, 4 stations only), rigorous or both; ``mc`` Monte
    Carlo trials (GUM S1) seeded by ``seed``; ``mc_workers`` > 1 splits a 4-station Monte Carlo
    across processes (reproducible for a given seed and worker count, docs/performance.md).
    A geometry error names ``context`` when given.
    """
    check_propagation(propagation)
    obs = sc.observations(records, sigma_default=sigma_d, order=order)
    try:
        result = sc.calibrate(obs)
    except GeometryError as exc:
        if context is None:
            raise
        raise GeometryError(exc.message, context=context, hint=exc.hint) from None
    n = obs.n_stations
    if propagation == "sequential" and n != 4:
        raise InputError(f"the sequential propagation (paper eq. 5) exists only for the 4-station "
                         f"closed form; this network has {n} stations", context="--propagation",
                         hint="use --propagation rigorous")
    methods = ("sequential", "rigorous") if propagation == "both" else (propagation,)
    rng, seed = rng_of(seed) if mc else (None, seed)
    workers = mc_workers if n == 4 else 1  # a network Monte Carlo runs in one process
    summaries, mcres = pr.propagate(result, methods, mc_n=mc, rng=rng, seed=seed, workers=workers)
    warnings = []
    if "sequential" in summaries and "rigorous" in summaries:
        warnings = pr.disagreements(summaries["sequential"], summaries["rigorous"], obs.names)
    if mcres is not None and mcres.n_valid < mcres.n:
        warnings.append(f"{mcres.n - mcres.n_valid} of {mcres.n} Monte Carlo trials had no real "
                        "solution and were left out")
    if result.dof == 0:
        warnings.append(f"{sc.NO_REDUNDANCY} (measure more distances, or a fifth station)")
    if propagation == "both" and n != 4:
        warnings.append("sequential propagation not shown: it exists only for the 4-station closed form")
    return SelfCalRun(obs, result, summaries, mcres, seed, tuple(warnings), sigma_d, workers)
