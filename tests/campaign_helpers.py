"""Small simulated campaigns with known truth, for the engine tests."""

from __future__ import annotations

from pathlib import Path

from fieldcal.resources import shipped
from fieldcal.sim.site import Site, load_site, simulate


def seed_site(**changes) -> Site:
    return load_site(shipped("templates", "site-seed-hall.yaml")).model_copy(update=changes)


def with_station(site: Site, procedure: str, station: str, **changes) -> Site:
    stations = [s.model_copy(update=changes) if (s.procedure, s.station) == (procedure, station) else s
                for s in site.stations]
    return site.model_copy(update={"stations": stations})


def make_campaign(tmp: Path, site: Site, name: str = "camp") -> Path:
    return simulate(site, Path(tmp) / name)
