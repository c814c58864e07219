"""Uncertainty of a self-calibration, three ways (docs/methods.md §8).

- ``sequential``: the paper's eq. 5. Each unknown of the closed form (eq. 4) is propagated
  from the distances *and* the earlier unknowns it uses, the earlier unknowns being treated as
  independent of the distances they came from. Reproduces the paper's eq. 6, 7 and figures.
- ``rigorous``: first order through the full Jacobian of the solution, ``J Sigma_d J^T``
  (closed form) = ``(A^T W A)^-1`` (least squares); correlations kept.
- ``monte_carlo``: GUM Supplement 1 (JCGM 101:2008): N simulated calibrations with normal
  distance noise, seeded, vectorised.

Summaries: sigma per coordinate, the variance sum sigma_m^2 (paper eq. 8), and the trace of
the inner-constraint (minimum-trace) covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldcal.core import selfcal as sc
from fieldcal.errors import GeometryError, InputError

METHODS = ("sequential", "rigorous", "monte_carlo")
DISAGREE_REL = 0.05
MC_CHUNK = 1_000_000
MC_CHUNK_CLOSED_FORM = 16_384  # trials per chunk of the closed-form Monte Carlo (cache-sized arrays)


# --------------------------------------------------------------------------- sequential


@dataclass(frozen=True)
class SequentialPropagation:
    """Paper eq. 5 evaluated term by term.

    unknowns : (6,) x2, x3, y3, x4, y4, z4, mm
    sigma    : (6,) mm
    terms    : per unknown name, a tuple of (input name, coefficient, input sigma); the
               variance is sum(coefficient**2 * sigma**2) over the terms (eq. 5)
    """

    unknowns: np.ndarray
    sigma: np.ndarray
    terms: dict


def sequential(d: np.ndarray, sigma: np.ndarray) -> SequentialPropagation:
    """The paper's eq. 5 for the 4-station closed form.

    d, sigma : (6,) mm, distances d21, d31, d32, d41, d42, d43 and their sigmas.
    """
    d = np.asarray(d, dtype=float)
    s = np.broadcast_to(np.asarray(sigma, dtype=float), (6,))
    x2, x3, y3, x4, y4, z4 = sc.closed_form_4(d)
    d21, d31, d32, d41, d42, d43 = d
    sd = dict(zip(("d21", "d31", "d32", "d41", "d42", "d43"), s))
    terms: dict[str, tuple] = {}
    sig: dict[str, float] = {}

    def put(name, items):
        terms[name] = tuple(items)
        sig[name] = float(np.sqrt(sum(c * c * v * v for _, c, v in items)))

    put("x2", [("d21", 1.0, sd["d21"])])                                   # eq. 5, row 1
    put("x3", [("d32", -d32 / x2, sd["d32"]), ("d31", d31 / x2, sd["d31"]),  # eq. 5, row 2
               ("x2", 0.5 * ((d32**2 - d31**2) / x2**2 + 1.0), sig["x2"])])
    put("y3", [("d31", d31 / y3, sd["d31"]), ("x3", -x3 / y3, sig["x3"])])   # eq. 5, row 3
    put("x4", [("d42", -d42 / x2, sd["d42"]), ("d41", d41 / x2, sd["d41"]),  # eq. 5, row 4
               ("x2", 0.5 * ((d42**2 - d41**2) / x2**2 + 1.0), sig["x2"])])
    num = d43**2 - d41**2 - d31**2 + 2 * x3 * x4
    put("y4", [("d43", -d43 / y3, sd["d43"]), ("d41", d41 / y3, sd["d41"]),  # eq. 5, row 5
               ("d31", d31 / y3, sd["d31"]), ("x3", -x4 / y3, sig["x3"]),
               ("x4", -x3 / y3, sig["x4"]), ("y3", 0.5 * num / y3**2, sig["y3"])])
    put("z4", [("d41", d41 / z4, sd["d41"]), ("x4", -x4 / z4, sig["x4"]),    # eq. 5, row 6
               ("y4", -y4 / z4, sig["y4"])])
    u = np.array([x2, x3, y3, x4, y4, z4])
    return SequentialPropagation(u, np.array([sig[k] for k in sc.UNKNOWNS_4]), terms)


def rigorous_closed_form(d: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Covariance (6, 6) mm^2 of x2..z4: J diag(sigma^2) J^T through the closed form."""
    j = sc.closed_form_jacobian(d)
    s = np.broadcast_to(np.asarray(sigma, dtype=float), (6,))
    return j @ np.diag(s**2) @ j.T


# --------------------------------------------------------------------------- Monte Carlo


@dataclass(frozen=True)
class MonteCarloResult:
    """GUM-S1 Monte Carlo summary of a vector output.

    mean, cov : (k,), (k, k) over the valid trials
    n, n_valid: trials run and trials that gave a finite result
    seed      : the seed recorded for the run (None if the caller passed a bare Generator)
    interval  : (k, 2) probabilistically symmetric coverage interval, or None
    """

    mean: np.ndarray
    cov: np.ndarray
    n: int
    n_valid: int
    seed: int | None
    generator: str
    interval: np.ndarray | None


# Models that can write their (k, N) output into a given array, with their k: a Monte Carlo
# that keeps no samples reuses one draw buffer and one output buffer for all its chunks.
_WRITES_INTO = {sc.closed_form_4: 6}


def _accumulate(model, x: np.ndarray, s: np.ndarray, n: int, rng: np.random.Generator, chunk: int,
                keep: bool):
    """n trials in chunks: (valid, shift, sum of y - shift, sum of outer products, kept samples).

    The draws of a chunk of m trials are ``rng.standard_normal((q, m))`` whatever the buffers;
    after the first chunk, a chunk whose sums are finite has no failed trial (a NaN or an
    infinity would make its row sum non-finite), so the element-wise finiteness mask is only
    built for the first chunk and for chunks that do have a failed trial.
    """
    shift = None
    s1 = s2 = None
    valid = 0
    kept = []
    done = 0
    q = len(x)
    into = not keep and model in _WRITES_INTO
    zbuf = np.empty(q * min(chunk, n))
    ybuf = None
    while done < n:
        m = min(chunk, n - done)
        z = zbuf[:q * m].reshape(q, m)
        rng.standard_normal(out=z)
        z *= s[:, None]
        z += x[:, None]
        if into:
            k = _WRITES_INTO[model]
            if ybuf is None:
                ybuf = np.empty(k * min(chunk, n))
            y = model(z, out=ybuf[:k * m].reshape(k, m))
        else:
            y = np.asarray(model(z), dtype=float)
        if shift is not None and into:
            y -= shift[:, None]                          # centred in place: y is our own buffer
            row = y.sum(axis=1)
            if not np.isfinite(row).all():
                y = y[:, np.all(np.isfinite(y), axis=0)]
                row = y.sum(axis=1)
            s1 += row
            s2 += y @ y.T
            valid += y.shape[1]
            done += m
            continue
        ok = np.all(np.isfinite(y), axis=0)
        if not ok.all():
            y = y[:, ok]
        if shift is None:
            shift = y.mean(axis=1) if y.shape[1] else np.zeros(len(y))
            s1 = np.zeros(len(y))
            s2 = np.zeros((len(y), len(y)))
        yc = y - shift[:, None]
        s1 += yc.sum(axis=1)
        s2 += yc @ yc.T
        valid += y.shape[1]
        if keep:
            kept.append(y)
        done += m
    return valid, shift, s1, s2, kept


def _mc_part(model, x, s, n, seed_seq, chunk, keep):
    """One worker's share of a split Monte Carlo: its own generator from a spawned seed."""
    valid, shift, s1, s2, kept = _accumulate(model, x, s, n, np.random.default_rng(seed_seq), chunk, keep)
    mean = shift + s1 / valid if valid else shift
    m2 = s2 - np.outer(s1, s1) / valid if valid else s2  # sum of (y - mean)(y - mean)^T
    return valid, mean, m2, (np.concatenate(kept, axis=1) if kept else None)


def split_counts(n: int, workers: int) -> list[int]:
    """How ``n`` trials are shared among ``workers`` (the first ones take the remainder)."""
    return [n // workers + (1 if k < n % workers else 0) for k in range(workers)]


def monte_carlo(model, x: np.ndarray, sigma: np.ndarray, n: int, rng: np.random.Generator | None, *,
                chunk: int = MC_CHUNK, coverage: float | None = None,
                seed: int | None = None, workers: int = 1) -> MonteCarloResult:
    """Propagate independent normal inputs N(x, sigma^2) through ``model`` (GUM S1, sec. 7).

    model : vectorised function (q, N) -> (k, N); NaN marks a failed trial
    x, sigma : (q,)
    coverage : e.g. 0.95 to keep the samples and return the symmetric coverage interval
    Mean and covariance are accumulated in chunks around the first chunk's mean.

    ``workers > 1`` splits the trials across that many processes (``model`` must pickle:
    a module-level function). Worker k draws from SeedSequence(seed).spawn(workers)[k] and
    the parts are combined in worker order (Chan et al.'s pairwise update), so a result is
    reproducible for a given seed *and* number of workers; other worker counts give another,
    equally valid, sample (docs/performance.md). ``rng`` is not used then; ``seed`` is required.
    """
    if n < 2:
        raise InputError(f"Monte Carlo needs at least 2 trials, got {n}")
    x = np.asarray(x, dtype=float)
    s = np.broadcast_to(np.asarray(sigma, dtype=float), x.shape)
    if workers > 1:
        return _monte_carlo_split(model, x, s, n, chunk, coverage, seed, workers)
    valid, shift, s1, s2, kept = _accumulate(model, x, s, n, rng, chunk, coverage is not None)
    _check_valid(valid, n)
    mean_c = s1 / valid
    cov = (s2 - valid * np.outer(mean_c, mean_c)) / (valid - 1)
    interval = None
    if coverage is not None:
        allv = np.concatenate(kept, axis=1)
        p = (1 - coverage) / 2
        interval = np.quantile(allv, [p, 1 - p], axis=1).T
    gen = type(rng.bit_generator).__name__
    return MonteCarloResult(mean_c + shift, cov, n, valid, seed, gen, interval)


def _check_valid(valid: int, n: int) -> None:
    """A Monte Carlo states a mean and a covariance only from at least 2 finite trials: when
    (nearly) every trial failed (no real solution), that is said, not a NaN or a zero sigma."""
    if valid < 2:
        raise GeometryError(f"{n - valid} of {n} Monte Carlo trials had no real solution: no Monte Carlo "
                            "uncertainty can be stated (the geometry is too close to degenerate for these "
                            "uncertainties)", hint="state the rigorous propagation without --mc, or improve the "
                                                   "geometry (longer baselines, a station off the plane)")


def _monte_carlo_split(model, x, s, n, chunk, coverage, seed, workers) -> MonteCarloResult:
    import multiprocessing as mp  # lazy import (start-up time): only a split Monte Carlo needs it

    if seed is None:
        raise InputError("a Monte Carlo split across processes needs a seed")
    counts = split_counts(n, workers)
    seqs = np.random.SeedSequence(seed).spawn(workers)
    keep = coverage is not None
    args = [(model, x, s, c, q, chunk, keep) for c, q in zip(counts, seqs) if c > 0]
    with mp.get_context("fork").Pool(len(args)) as pool:
        parts = pool.starmap(_mc_part, args)
    total, mean, m2 = 0, None, None
    for valid, mean_k, m2_k, _ in parts:
        if not valid:
            continue
        if mean is None:
            total, mean, m2 = valid, mean_k, m2_k
            continue
        both = total + valid
        delta = mean_k - mean
        mean = mean + delta * (valid / both)
        m2 = m2 + m2_k + np.outer(delta, delta) * (total * valid / both)
        total = both
    _check_valid(total, n)
    interval = None
    if keep:
        allv = np.concatenate([p[3] for p in parts if p[3] is not None], axis=1)
        p = (1 - coverage) / 2
        interval = np.quantile(allv, [p, 1 - p], axis=1).T
    return MonteCarloResult(mean, m2 / (total - 1), n, total, seed, f"PCG64 x {len(args)} (SeedSequence.spawn)",
                            interval)


def mc_closed_form(d: np.ndarray, sigma: np.ndarray, n: int, rng: np.random.Generator | None, **kw):
    """Monte Carlo of the 4-station closed form; output (6,) x2..z4.

    ``workers`` > 1 splits the trials across processes, in chunks of MC_CHUNK_CLOSED_FORM
    (cache-sized arrays: several times faster than one big chunk). One worker keeps the
    chunking it always had, so a seed gives the numbers it gave before.
    """
    if kw.get("workers", 1) > 1:
        kw.setdefault("chunk", MC_CHUNK_CLOSED_FORM)
    return monte_carlo(sc.closed_form_4, d, sigma, n, rng, **kw)


def mc_network(result: sc.SelfCalResult, n: int, rng: np.random.Generator, *,
               chunk: int = 4000, seed: int | None = None) -> MonteCarloResult:
    """Monte Carlo of a least-squares network: each trial re-solved (vectorised Gauss-Newton).

    Output: the 3n - 6 free coordinates of the 3-2-1 datum.
    """
    obs = result.observations
    free = sc.free_index(obs.n_stations)
    comp = result.coordinates.copy()
    dist, _ = sc.design_matrix(comp, obs.i, obs.j)

    def model(z):
        xs = sc.batch_least_squares(comp, obs, z.T)
        return xs[:, free].T

    # Simulate around the adjusted (consistent) distances: the MC then tests the estimator.
    return monte_carlo(model, dist, obs.sigma, n, rng, chunk=chunk, seed=seed)


# --------------------------------------------------------------------------- summaries


@dataclass(frozen=True)
class Summary:
    """One propagation's headline figures for a calibration.

    method        : 'sequential', 'rigorous' or 'monte_carlo'
    sigma         : (n, 3) mm per station coordinate (zeros for the datum-fixed ones)
    variance_sum  : mm^2, sigma_m^2 (paper eq. 8)
    inner_trace   : mm^2, trace of the inner-constraint covariance (NaN for sequential, which
                    has no covariance)
    covariance    : (3n, 3n) mm^2 or None (sequential)
    """

    method: str
    sigma: np.ndarray
    variance_sum: float
    inner_trace: float
    covariance: np.ndarray | None


def _embed(cov_free: np.ndarray, n: int) -> np.ndarray:
    full = np.zeros((3 * n, 3 * n))
    f = sc.free_index(n)
    full[np.ix_(f, f)] = cov_free
    return full


def _summary(method: str, cov: np.ndarray, x: np.ndarray) -> Summary:
    sig = np.sqrt(np.clip(np.diag(cov), 0, None)).reshape(-1, 3)
    inner = float(np.trace(sc.to_inner_constraint(cov, x)))
    return Summary(method, sig, float(np.trace(cov)), inner, cov)


def four_station_distances(obs: sc.DistanceObservations) -> tuple[np.ndarray, np.ndarray]:
    """(6,) weighted mean distances d21..d43 and their (6,) sigmas (repeats combined)."""
    means = obs.pair_means()
    d = np.array([means[(b, a)][0] for a, b in sc.PAIRS_4])
    s = np.array([means[(b, a)][1] for a, b in sc.PAIRS_4])
    return d, s


def propagate(result: sc.SelfCalResult, methods=("sequential", "rigorous"), *, mc_n: int = 0,
              rng: np.random.Generator | None = None, seed: int | None = None, workers: int = 1):
    """Run the requested propagations for a calibration.

    ``workers`` > 1 splits a 4-station (closed-form) Monte Carlo across processes, seeded by
    SeedSequence(seed).spawn(workers) (see monte_carlo); a network Monte Carlo runs in one.
    Returns (summaries: dict method -> Summary, mc: MonteCarloResult | None).
    'sequential' is only defined for n = 4 (the closed form); it is skipped otherwise.
    """
    n = result.observations.n_stations
    x = result.coordinates
    out: dict[str, Summary] = {}
    mc = None
    if "sequential" in methods and n == 4:
        d, s = four_station_distances(result.observations)
        seq = sequential(d, s)
        sig = np.zeros((4, 3))
        sig.flat[list(sc.UNKNOWN_INDEX_4)] = seq.sigma
        out["sequential"] = Summary("sequential", sig, float(np.sum(seq.sigma**2)), float("nan"), None)
    if "rigorous" in methods:
        out["rigorous"] = _summary("rigorous", result.covariance, x)
    if mc_n:
        if rng is None:
            raise InputError("Monte Carlo needs a random generator (rng)")
        if n == 4:
            d, s = four_station_distances(result.observations)
            mc = mc_closed_form(d, s, mc_n, rng, seed=seed, workers=workers)
            cov = np.zeros((12, 12))
            idx = list(sc.UNKNOWN_INDEX_4)
            cov[np.ix_(idx, idx)] = mc.cov
        else:
            mc = mc_network(result, mc_n, rng, seed=seed)
            cov = _embed(mc.cov, n)
        out["monte_carlo"] = _summary("monte_carlo", cov, x)
    return out, mc


def disagreements(a: Summary, b: Summary, names, rel: float = DISAGREE_REL) -> list[str]:
    """Plain statements where two propagations differ by more than ``rel`` (default 5 %)."""
    msgs = []
    worst, where = 0.0, ""
    for k, nm in enumerate(names):
        for ax, axn in enumerate("xyz"):
            sa, sb = a.sigma[k, ax], b.sigma[k, ax]
            if sb > 0 and abs(sa / sb - 1) > worst:
                worst, where = abs(sa / sb - 1), f"{nm} {axn}"
    if worst > rel:
        msgs.append(f"{a.method} and {b.method} propagation disagree by up to {100 * worst:.1f} % "
                    f"(sigma of {where}); the {a.method} figures treat intermediate unknowns as "
                    "independent of the distances they came from, the rigorous ones do not")
    vs = abs(a.variance_sum / b.variance_sum - 1) if b.variance_sum else 0.0
    if vs > rel:
        msgs.append(f"{a.method} and {b.method} variance sums differ by {100 * vs:.1f} % "
                    f"({a.variance_sum:.6g} vs {b.variance_sum:.6g} mm^2)")
    return msgs
