"""Small simulated campaigns with known truth, for the engine tests."""

from __future__ import annotations

from pathlib import Path

from fieldcal.resources import shipped
from fieldcal.sim.site import Site, load_site, simulate


def seed_site(auto: bool = False, **changes) -> Site:
    """The demo's site; with the recipes' fixed round tolerances unless ``auto`` (the template
    itself says round_tol_mm: auto)."""
    site = load_site(shipped("templates", "site-seed-hall.yaml"))
    if not auto:
        procs = [p.model_copy(update={"parameters": {k: v for k, v in p.parameters.items() if k != "round_tol_mm"}})
                 for p in site.procedures]
        site = site.model_copy(update={"procedures": procs})
    return site.model_copy(update=changes)


def with_station(site: Site, procedure: str, station: str, **changes) -> Site:
    stations = [s.model_copy(update=changes) if (s.procedure, s.station) == (procedure, station) else s
                for s in site.stations]
    return site.model_copy(update={"stations": stations})


def make_campaign(tmp: Path, site: Site, name: str = "camp") -> Path:
    return simulate(site, Path(tmp) / name)
