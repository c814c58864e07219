"""The network adjustment: Gauss-Newton with a Levenberg-Marquardt fallback, statistics,
iterative data snooping and optional variance components (docs/network.md).

    from fieldcal.core.network import adjust, Network, Options
    res = adjust(network, Options(alpha=0.05))
    res.sigma0, res.points_xyz, res.points_cov, res.rows, res.removed
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fieldcal.core.network import datum as datum_mod
from fieldcal.core.network.blocks import apply_step, build_blocks, make_layout, make_weights
from fieldcal.core.network.model import LEVELLED, State
from fieldcal.core.network.normal import assemble, covariance, factor, solve
from fieldcal.core.network.problem import Network, Options, check_network
from fieldcal.core.network.start import reference_station, start_state
from fieldcal.core.network.stats import block_stats, critical_values, ellipsoid_axes, global_test
from fieldcal.errors import GeometryError

TOL_MM = 1e-7
TOL_RAD = 1e-11
TOL_SCALE = 1e-12
KIND_NAMES = {"shot": ("hz", "v", "d"), "dist": ("dist",), "nominal": ("nominal_x", "nominal_y", "nominal_z"),
              "level": ("level_x", "level_y")}


@dataclass
class Adjustment:
    network: Network
    converged: bool
    iterations: int
    chi2: float
    dof: int
    sigma0: float
    global_test: dict
    datum_kind: str
    datum_points: list
    reference: str | None
    state: State
    points_cov: np.ndarray           # (n_pts, 3, 3) mm^2, a priori (sigma0 = 1)
    stations_cov: list               # per station: (width, width) over its slots
    rows: dict                       # per observation row: arrays (see _rows)
    removed: list = field(default_factory=list)
    critical: object = None
    variance_factors: dict = field(default_factory=dict)
    active: np.ndarray | None = None

    @property
    def points_xyz(self) -> np.ndarray:
        return self.state.points

    def ellipsoids_95(self) -> np.ndarray:
        return ellipsoid_axes(self.points_cov)

    def flagged(self) -> np.ndarray:
        """Rows left flagged by the w test (shots and distances that were not removed)."""
        return self.rows["outlier"] & ~self.rows["removed"]

    def ok(self) -> bool:
        return self.global_test["outcome"] == "pass" and not self.flagged().any()


def _linearise(net, lay, w, state, active, dist_active):
    blocks = build_blocks(net, lay, w, state, active, dist_active)
    return blocks, assemble(blocks, lay.n_p, lay.n_s)


def _iterate(net, lay, w, state: State, active, dist_active, max_iterations: int):
    blocks, nm = _linearise(net, lay, w, state, active, dist_active)
    lam = 0.0
    for it in range(1, max_iterations + 1):
        f, f_lam = factor(nm, lam, net.describe), lam
        dx_p, dx_s = solve(f, nm)
        trial = state.copy()
        big = apply_step(net, lay, trial, dx_p, dx_s)
        small = big["mm"] < TOL_MM and big["rad"] < TOL_RAD and big["scale"] < TOL_SCALE
        if not (np.isfinite(big["mm"]) and np.isfinite(big["rad"])):
            raise GeometryError("the adjustment diverged (a non-finite step)", hint=_NOT_CONVERGED_HINT)
        t_blocks, t_nm = _linearise(net, lay, w, trial, active, dist_active)
        if t_nm.cost <= nm.cost * (1 + 1e-10) + 1e-9 or small:
            state, blocks, nm = trial, t_blocks, t_nm
            lam = lam / 10 if lam > 1e-7 else 0.0
            if small:
                # the factor of the last linearisation serves the covariance: the final step was
                # below 1e-7 mm, so its Jacobian is the solution's to that level
                return state, blocks, nm, it, (f if f_lam == 0.0 else factor(nm, 0.0, net.describe))
        else:
            lam = 1e-4 if lam == 0 else lam * 10
            if lam > 1e10:
                break
    raise GeometryError(f"the adjustment did not converge in {max_iterations} iterations "
                        f"(last step {big['mm']:.3g} mm, {big['rad']:.3g} rad)", hint=_NOT_CONVERGED_HINT)


_NOT_CONVERGED_HINT = ("check units, angle conventions (hz: ccw|cw, vertical: zenith|elevation) and point names; "
                       "a wrong convention gives start values far from the solution")


def _all_stats(net, blocks, cov, dof, opt, n_tests):
    crit = critical_values(opt.alpha, opt.power, n_tests, dof)
    return crit, [block_stats(b, cov, crit.delta0, b.kind == "shot") for b in blocks]


def _n_tests(blocks) -> int:
    return int(sum(b.l.size for b in blocks if b.kind in ("shot", "dist")))


def _worst(stats_list, crit, active, dist_active):
    """(kind, index into the full shot / distance arrays, row, w) of the worst flagged observation."""
    best = None
    for st in stats_list:
        if st.kind not in ("shot", "dist"):
            continue
        a = np.abs(st.w)
        if a.size == 0:
            continue
        m, k = np.unravel_index(int(np.argmax(a)), a.shape)
        if a[m, k] > crit.w and (best is None or a[m, k] > best[3]):
            full = np.flatnonzero(active if st.kind == "shot" else dist_active)[m]
            best = (st.kind, int(full), int(k), float(st.w[m, k]), float(st.estimate[m, k]))
    return best


def _variance_components(net, lay, w, state, active, dist_active, opt, groups):
    """Iterated simplified variance components per (instrument, observable) group; rescales w."""
    factors = {g: 1.0 for g in set(groups.values())}
    for _ in range(20):
        blocks, nm = _linearise(net, lay, w, state, active, dist_active)
        f = factor(nm, 0.0, net.describe)
        cov = covariance(f)
        dof = int(sum(b.l.size for b in blocks)) - lay.n_p * 3 - lay.n_s
        _, sts = _all_stats(net, blocks, cov, dof, opt, _n_tests(blocks))
        sums: dict = {}
        for b, st in zip(blocks, sts):
            if b.kind not in ("shot", "dist"):
                continue
            idx = np.flatnonzero(active if b.kind == "shot" else dist_active)
            for k in range(b.l.shape[1]):
                keys = [groups[(b.kind, int(i), k)] for i in idx]
                for key, vv, rr in zip(keys, b.l[:, k] ** 2, st.r[:, k]):
                    s = sums.setdefault(key, [0.0, 0.0])
                    s[0] += vv
                    s[1] += rr
        change = 0.0
        for key, (vv, rr) in sums.items():
            if rr <= 1.0:
                continue
            c = vv / rr
            factors[key] *= c
            change = max(change, abs(c - 1))
            sel = [(kind, i, k) for (kind, i, k), g in groups.items() if g == key]
            for kind, i, k in sel:
                if kind == "shot":
                    w.shots[i, k, :] /= np.sqrt(c)
                else:
                    w.dist[i] /= np.sqrt(c)
        state = _iterate(net, lay, w, state, active, dist_active, opt.max_iterations)[0]
        if change < 1e-3:
            break
    return state, {k: float(np.sqrt(v)) for k, v in factors.items()}


def adjust(net: Network, opt: Options | None = None) -> Adjustment:
    opt = opt or Options()
    check_network(net)
    datum_mod.check_datum(net)
    K = datum_mod.datum_points(net)
    ref = reference_station(net) if net.datum.kind in ("free", "station") else None
    start = start_state(net, ref)
    lay = make_layout(net, ref)
    w = make_weights(net)
    active = np.ones(len(net.shots), bool)
    dist_active = np.ones(len(net.distances), bool)
    state, blocks, nm, iterations, f = _iterate(net, lay, w, start.copy(), active, dist_active,
                                                opt.max_iterations)
    factors = {}
    if opt.variance_components:
        groups = {}
        for i, s in enumerate(net.shots.station):
            for k, name in enumerate(("hz", "v", "d")):
                groups[("shot", i, k)] = f"{net.stations[int(s)].instrument or 'instrument'}:{name}"
        for i in range(len(net.distances)):
            groups[("dist", i, 0)] = "distances"
        state, factors = _variance_components(net, lay, w, state, active, dist_active, opt, groups)
        state, blocks, nm, it2, f = _iterate(net, lay, w, state, active, dist_active, opt.max_iterations)
        iterations += it2
    removed = []
    cap = max(5, int(opt.max_removed_fraction * len(net.shots)))
    while True:
        cov = covariance(f)
        dof = int(sum(b.l.size for b in blocks)) - lay.n_p * 3 - lay.n_s
        crit, sts = _all_stats(net, blocks, cov, dof, opt, _n_tests(blocks))
        if not opt.snoop or len(removed) >= cap:
            break
        worst = _worst(sts, crit, active, dist_active)
        if worst is None:
            break
        kind, idx, k, wval, est = worst
        mask = active if kind == "shot" else dist_active
        mask[idx] = False
        try:
            state2, blocks2, nm2, it2, f2 = _iterate(net, lay, w, state.copy(), active, dist_active,
                                                     opt.max_iterations)
        except GeometryError:
            mask[idx] = True       # removing it would leave the network undetermined: keep it flagged
            break
        removed.append(_removed_row(net, kind, idx, k, wval, est, sts, active if kind == "shot" else dist_active))
        state, blocks, nm, f = state2, blocks2, nm2, f2
        iterations += it2
    chi2 = float(nm.cost)
    sigma0 = float(np.sqrt(chi2 / dof)) if dof > 0 else float("nan")
    if net.datum.kind == "free":
        tr = datum_mod.free_transform(net, lay, state, start, cov, f, K)
    else:
        tr = datum_mod.plain(net, lay, cov, f)
    st_cov = []
    for i, spec in enumerate(net.stations):
        cols = tr.cols_full[i, :spec.width]
        st_cov.append(tr.Qss[np.ix_(cols, cols)])
    rows = _rows(net, blocks, sts, crit, sigma0, active, dist_active, removed)
    return Adjustment(
        network=net, converged=True, iterations=iterations, chi2=chi2, dof=dof, sigma0=sigma0,
        global_test=global_test(chi2, dof, opt.alpha), datum_kind=net.datum.kind,
        datum_points=[net.point_names[j] for j in K],
        reference=net.stations[ref].name if ref is not None else None, state=state, points_cov=tr.Qpp,
        stations_cov=st_cov, rows=rows, removed=removed, critical=crit, variance_factors=factors, active=active)


def _removed_row(net, kind, idx, k, wval, est, sts, mask):
    if kind == "shot":
        s = net.shots
        return {"station": net.stations[int(s.station[idx])].name, "point": net.point_names[int(s.point[idx])],
                "kind": KIND_NAMES["shot"][k], "w": wval, "estimated_error": est, "index": idx,
                "where": s.label(idx)}
    d = net.distances
    return {"station": None, "point": f"{net.point_names[int(d.i[idx])]}-{net.point_names[int(d.j[idx])]}",
            "kind": "dist", "w": wval, "estimated_error": est, "index": idx, "where": d.label(idx)}


def _rows(net, blocks, sts, crit, sigma0, active, dist_active, removed) -> dict:
    """Flat per-row arrays over shots (3 rows each), distances, nominals and level readings."""
    cols = {k: [] for k in ("station", "point", "kind", "residual", "w", "tau", "redundancy", "mdb",
                            "mdb_effect_mm", "estimated_error", "outlier", "removed", "where")}
    for b, st in zip(blocks, sts):
        m, k = b.l.shape
        names = KIND_NAMES[b.kind]
        if b.kind == "shot":
            idx = np.flatnonzero(active)
            stn = [net.stations[int(i)].name for i in net.shots.station[idx]]
            pts = [net.point_names[int(j)] for j in net.shots.point[idx]]
            where = [net.shots.label(i) for i in idx]
        elif b.kind == "dist":
            idx = np.flatnonzero(dist_active)
            d = net.distances
            stn = [None] * m
            pts = [f"{net.point_names[int(d.i[i])]}-{net.point_names[int(d.j[i])]}" for i in idx]
            where = [d.label(i) for i in idx]
        elif b.kind == "nominal":
            known = set(net.point_names)
            stn, pts, where = [None] * m, [n for n in net.datum.nominal if n in known], [""] * m
        else:
            lv = [s for s in net.stations if s.kind not in (LEVELLED, "6dof")]
            stn, pts, where = [s.name for s in lv], [None] * m, [""] * m
        tested = b.kind in ("shot", "dist")
        for c in range(k):
            cols["station"] += stn
            cols["point"] += pts
            cols["kind"] += [names[c]] * m
            cols["residual"].append(st.v[:, c])
            cols["w"].append(st.w[:, c])
            cols["tau"].append(st.w[:, c] / sigma0 if sigma0 > 0 else st.w[:, c] * np.nan)
            cols["redundancy"].append(st.r[:, c])
            cols["mdb"].append(st.mdb[:, c])
            cols["mdb_effect_mm"].append(st.effect_mm[:, c] if st.effect_mm is not None else np.full(m, np.nan))
            cols["estimated_error"].append(st.estimate[:, c])
            cols["outlier"].append(np.abs(st.w[:, c]) > crit.w if tested else np.zeros(m, bool))
            cols["removed"].append(np.zeros(m, bool))
            cols["where"] += where
    for r in removed:
        cols["station"].append(r["station"])
        cols["point"].append(r["point"])
        cols["kind"].append(r["kind"])
        for key in ("residual", "tau", "redundancy", "mdb", "mdb_effect_mm"):
            cols[key].append(np.array([np.nan]))
        cols["w"].append(np.array([r["w"]]))
        cols["estimated_error"].append(np.array([r["estimated_error"]]))
        cols["outlier"].append(np.array([True]))
        cols["removed"].append(np.array([True]))
        cols["where"].append(r["where"])
    out = {}
    for key, val in cols.items():
        if key in ("station", "point", "kind", "where"):
            out[key] = val
        else:
            out[key] = np.concatenate(val) if val else np.zeros(0)
    return out
