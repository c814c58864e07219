"""Scale the shipped demo site to many points per station (for bench_run.py and profiling).

Every role of the seed hall (outer ERS, inner ERS, check points) grows to ``k`` points
scattered within 250 mm of the demo's own points of that role, and every recipe parameter
that lists the role's points lists them all. Each station sees what it sees in the demo,
scaled the same way: a campaign with about ``points_per_station`` points per station. Every
published point states its uncertainty at any size (docs/uncertainty.md, "Factored form"); above
the points the risk of a tolerance is stated for (MAX_JOINT_POINTS: its joint covariance is
dense), an ``auto`` tolerance of the site takes its recipe's number instead (auto would be refused).

    python bench/bigsite.py OUT_DIR --points-per-station 1000 [--rounds 3] [--seed 6]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROLES = {"outer_ers": ["ERS1", "ERS2", "ERS3", "ERS4"], "inner_ers": ["ERS5", "ERS6", "ERS7", "ERS8"],
         "check_points": ["P1", "P2", "P3", "P4"]}
# the seven demo stations see 10 role-sets between them (three see two roles, four one, plus
# TB1/TB2): k = 0.7 N per role gives about N points per station on average (7 N per round)
STATION_ROLE_WEIGHT = 10 / 7


def big_site(points_per_station: int, rounds: int = 3, seed: int = 6):
    from fieldcal.procedure.load import load_recipe, resolve_path
    from fieldcal.procedure.uncertainty import MAX_JOINT_POINTS
    from fieldcal.resources import shipped
    from fieldcal.sim.site import load_site

    site = load_site(shipped("templates", "site-seed-hall.yaml"))
    k = max(4, round(points_per_station / STATION_ROLE_WEIGHT))
    rng = np.random.default_rng(seed)
    points = {n: v for n, v in site.points.items() if n in ("TB1", "TB2")}
    members: dict[str, list[str]] = {}
    for role, demo in ROLES.items():
        names = []
        for j in range(k):
            base = demo[j % len(demo)]
            name = base if j < len(demo) else f"{base}_{j // len(demo)}"
            off = np.zeros(3) if j < len(demo) else rng.uniform(-250.0, 250.0, 3)
            points[name] = [float(x) for x in np.asarray(site.points[base]) + off]
            names.append(name)
        members[role] = names
    by_name = {n: role for role, names in ROLES.items() for n in names}
    stations = []
    for st in site.stations:
        sees, done = [], set()
        for p in st.sees:
            role = by_name.get(p)
            if role is None:
                sees.append(p)
            elif role not in done:
                sees += members[role]
                done.add(role)
        stations.append(st.model_copy(update={"sees": sees}))
    procs = []
    for proc in site.procedures:
        known = load_recipe(resolve_path(proc.run)).recipe.parameters
        params = dict(proc.parameters)
        params.update({role: members[role] for role in ROLES if role in known})
        if points_per_station > MAX_JOINT_POINTS:  # no stated risk: auto is refused there
            for key, value in list(params.items()):
                if isinstance(value, str) and value.strip().lower().startswith("auto"):
                    params[key] = known[key].default  # the recipe's own number (docs/uncertainty.md)
        if "rounds" in known:
            params["rounds"] = rounds
        procs.append(proc.model_copy(update={"parameters": params}))
    return site.model_copy(update={"points": points, "stations": stations, "procedures": procs,
                                   "rounds": rounds, "seed": seed})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--points-per-station", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=6)
    args = ap.parse_args()
    from fieldcal.sim.site import simulate

    folder = simulate(big_site(args.points_per_station, args.rounds, args.seed), Path(args.out))
    print(folder)


if __name__ == "__main__":
    main()
