"""Station layouts for self-calibration: the paper's layouts and its simulation study.

Paper sec. 3-4 (Hu et al. 2014, Chinese J. Lasers 41(1) 0108006): layout 1 the tri-rectangular
pyramid (M2 on x, M3 on y, M4 on z), layout 2 the regular tetrahedron, layout 3 a general
layout (table 1). The simulation study (tables 2 and 3) repeats `calibrations` noisy
calibrations in each of `experiments` experiments and reports per unknown the mean value MV
and the standard deviation, the residual sum of squares of MV against the designed values
(RSS) and sigma_m^2 (eq. 8). Beside it we set the analytic sigma by the sequential (eq. 5) and
the rigorous propagation and a large Monte Carlo run, and say which layout wins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.core import propagation as pr
from fieldcal.core import selfcal as sc
from fieldcal.errors import GeometryError, InputError

# Paper table 1. Layout 3 prints y4 = 550, but table 3's mean values (5499.997, 5500.007,
# 5499.997), its RSS (~1e-4 mm^2) and its sigmas all follow from y4 = 5500: we use 5500.
PAPER_GENERAL = (5000.0, 2500.0, 3700.0, 3200.0, 5500.0, 3000.0)
PAPER_EDGE = 5000.0
STANDARD = ("tri-rectangular", "regular-tetrahedron", "general")


@dataclass(frozen=True)
class Layout:
    """A named set of station positions.

    name        : label used in reports
    names       : station names, datum order (M1 ...)
    coordinates : (n, 3) mm, any frame; analysed in the 3-2-1 datum
    """

    name: str
    names: tuple[str, ...]
    coordinates: np.ndarray

    @property
    def datum(self) -> np.ndarray:
        """(n, 3) mm, the designed coordinates in the 3-2-1 datum (mirrored if M4 is below)."""
        return sc.datum_321(self.coordinates)[0]


def _names(n: int) -> tuple[str, ...]:
    return tuple(f"M{k + 1}" for k in range(n))


def from_unknowns(name: str, u) -> Layout:
    """A 4-station layout from the six datum unknowns x2, x3, y3, x4, y4, z4 (mm)."""
    return Layout(name, _names(4), sc.unknowns_to_coordinates(np.asarray(u, dtype=float)))


def tri_rectangular(x2: float, y3: float, z4: float) -> Layout:
    """Paper layout 1: M1M2, M1M3, M1M4 mutually perpendicular (x3 = x4 = y4 = 0)."""
    return from_unknowns("tri-rectangular", (x2, 0.0, y3, 0.0, 0.0, z4))


def regular_tetrahedron(edge: float) -> Layout:
    """Paper layout 2: all six edges equal to ``edge`` mm."""
    e = float(edge)
    return from_unknowns("regular-tetrahedron",
                         (e, e / 2, e * np.sqrt(3) / 2, e / 2, e * np.sqrt(3) / 6, e * np.sqrt(2 / 3)))


def general(u=PAPER_GENERAL) -> Layout:
    """Paper layout 3 (table 1, with y4 = 5500 as its simulation used; see PAPER_GENERAL)."""
    return from_unknowns("general", u)


def standard_layout(name: str, *, x2=None, y3=None, z4=None, edge=None) -> Layout:
    """One of the paper's layouts by name, sized by the options (paper defaults otherwise)."""
    if name == "tri-rectangular":
        tet = regular_tetrahedron(edge or PAPER_EDGE).datum  # sized like the tetrahedron it is compared with
        return tri_rectangular(x2 or tet[1, 0], y3 or tet[2, 1], z4 or tet[3, 2])
    if name == "regular-tetrahedron":
        return regular_tetrahedron(edge or PAPER_EDGE)
    if name == "general":
        return general()
    raise InputError(f"unknown layout '{name}'", hint="use " + ", ".join(STANDARD) + " or a YAML file")


def observations_for(layout: Layout, sigma_d: float) -> sc.DistanceObservations:
    """Exact distances of every pair, each with sigma_d (the simulation's input)."""
    x = layout.datum
    n = len(x)
    rec = [(layout.names[a], layout.names[b], float(np.linalg.norm(x[a] - x[b])), sigma_d)
           for b in range(n) for a in range(b + 1, n)]
    return sc.observations(rec, order=layout.names)


def unknown_labels(names) -> list[str]:
    """Labels of the 3n - 6 datum unknowns: x2, x3, y3, x4, y4, z4, x5, y5, z5, ..."""
    return [f"{'xyz'[i % 3]}{i // 3 + 1}" for i in sc.free_index(len(names))]


def simulate_calibrations(layout: Layout, sigma_d: float, count: int,
                          rng: np.random.Generator) -> np.ndarray:
    """``count`` noisy self-calibrations of a layout; returns (count, 3n - 6) unknowns, mm."""
    obs = observations_for(layout, sigma_d)
    noisy = obs.d[None, :] + sigma_d * rng.standard_normal((count, len(obs.d)))
    if obs.n_stations == 4:
        order = [next(k for k in range(6) if {obs.i[k], obs.j[k]} == {a, b}) for a, b in sc.PAIRS_4]
        return sc.closed_form_4(noisy[:, order].T).T
    xs = sc.batch_least_squares(layout.datum, obs, noisy, iterations=4)
    return xs[:, sc.free_index(obs.n_stations)]


@dataclass(frozen=True)
class Experiment:
    """One experiment of the study: MV and sigma per unknown (3n - 6,), RSS and sigma_m^2."""

    mean: np.ndarray
    sigma: np.ndarray
    rss: float
    variance_sum: float


@dataclass(frozen=True)
class LayoutStudy:
    """A layout's designed values, simulated experiments and analytic/MC propagation.

    designed   : (3n - 6,) mm, datum unknowns
    labels     : their names (x2, x3, ...)
    experiments: the simulation study (paper tables 2 and 3)
    summaries  : method -> pr.Summary ('sequential' for n = 4, 'rigorous', 'monte_carlo')
    """

    layout: Layout
    designed: np.ndarray
    labels: tuple[str, ...]
    experiments: tuple[Experiment, ...]
    summaries: dict
    mc_n: int
    calibrations: int

    def unknown_sigma(self, method: str) -> np.ndarray:
        """(3n - 6,) sigma of each unknown by one propagation method."""
        return self.summaries[method].sigma.reshape(-1)[sc.free_index(len(self.layout.names))]


def study(layout: Layout, sigma_d: float, *, experiments: int = 3, calibrations: int = 10,
          mc_n: int = 200_000, rng: np.random.Generator) -> LayoutStudy:
    """Run the paper's simulation study and the three propagations for one layout."""
    if experiments < 1 or calibrations < 2:
        raise InputError("need at least 1 experiment of at least 2 calibrations")
    if sigma_d <= 0:
        raise InputError(f"sigma_d must be positive, got {sigma_d}")
    obs = observations_for(layout, sigma_d)
    try:
        result = sc.calibrate(obs)
    except GeometryError as exc:
        raise GeometryError(f"layout '{layout.name}': {exc.message}", hint=exc.hint) from None
    designed = layout.datum.reshape(-1)[sc.free_index(obs.n_stations)]
    exps = []
    for _ in range(experiments):
        u = simulate_calibrations(layout, sigma_d, calibrations, rng)
        mv, sd = np.nanmean(u, axis=0), np.nanstd(u, axis=0, ddof=1)
        exps.append(Experiment(mv, sd, float(np.sum((mv - designed) ** 2)), float(np.sum(sd**2))))
    summaries, _ = pr.propagate(result, ("sequential", "rigorous"), mc_n=mc_n, rng=rng)
    return LayoutStudy(layout, designed, tuple(unknown_labels(obs.names)), tuple(exps), summaries, mc_n,
                       calibrations)


@dataclass(frozen=True)
class Verdict:
    """Which layout wins one criterion (smaller is better) and by how much."""

    criterion: str
    values: dict
    winner: str
    runner_up: str
    margin_pct: float

    def sentence(self) -> str:
        if not self.runner_up:
            return f"{self.criterion}: only {self.winner}"
        return (f"{self.criterion}: {self.winner} wins, {self.margin_pct:.1f} % below "
                f"{self.runner_up} ({self.values[self.winner]:.4g} vs {self.values[self.runner_up]:.4g})")


def verdicts(studies) -> list[Verdict]:
    """Winners under the simulated RSS and sigma_m^2 and the analytic/MC figures."""
    crit: dict[str, dict[str, float]] = {}

    def add(c, name, v):
        if np.isfinite(v):
            crit.setdefault(c, {})[name] = v

    for s in studies:
        nm = s.layout.name
        add("simulated RSS, mm^2 (mean of experiments)", nm, float(np.mean([e.rss for e in s.experiments])))
        add("simulated sigma_m^2, mm^2 (mean of experiments)", nm,
            float(np.mean([e.variance_sum for e in s.experiments])))
        for m in pr.METHODS:
            if m in s.summaries:
                add(f"{m} sigma_m^2, mm^2", nm, s.summaries[m].variance_sum)
        add("rigorous inner-constraint trace, mm^2", nm, s.summaries["rigorous"].inner_trace)
        if "monte_carlo" in s.summaries:
            add("monte_carlo inner-constraint trace, mm^2", nm, s.summaries["monte_carlo"].inner_trace)
    out = []
    for c, vals in crit.items():
        ranked = sorted(vals, key=vals.get)
        if len(ranked) == 1:
            out.append(Verdict(c, vals, ranked[0], "", 0.0))
            continue
        best, second = ranked[0], ranked[1]
        margin = 100.0 * (1 - vals[best] / vals[second]) if vals[second] else 0.0
        out.append(Verdict(c, vals, best, second, margin))
    return out


def compare(layouts, sigma_d: float, *, experiments: int = 3, calibrations: int = 10,
            mc_n: int = 200_000, rng: np.random.Generator):
    """The paper's comparison for several layouts: (studies, verdicts)."""
    studies = [study(lay, sigma_d, experiments=experiments, calibrations=calibrations, mc_n=mc_n, rng=rng)
               for lay in layouts]
    return studies, verdicts(studies)
