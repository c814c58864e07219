"""The demo campaign: the seed's hall simulated, all five procedures run.

A Leica AT901-class tracker (docs/methods.md §10) measures the seed's hall (Yu et al. 2017:
ERS1-ERS8 and P1-P4 from its tables 1, 2 and 5) from seven stations; fieldcal builds the
external field, the inner field by the three methods, and the consistency check.
"""

from __future__ import annotations

import secrets
import shutil
from pathlib import Path

from fieldcal.app.campaigns import run
from fieldcal.errors import InputError
from fieldcal.resources import shipped
from fieldcal.sim.site import load_site, simulate

MARKER = ".fieldcal-demo"


def prepare_folder(out) -> Path:
    """An empty folder for the demo; a previous demo folder (with its marker) is replaced."""
    out = Path(out)
    if out.exists():
        if not (out / MARKER).is_file():
            if any(out.iterdir()):
                raise InputError("the demo folder exists and is not a previous demo", context=str(out),
                                 hint="give another folder with --out")
        else:
            shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def run_demo(out, seed: int | None = None):
    """Simulate the seed hall into ``out`` and run it. Returns (folder, RunReport)."""

    folder = prepare_folder(out)
    site = load_site(shipped("templates", "site-seed-hall.yaml"))
    if seed is None:  # no hand-picked seed: every demo is a fresh honest campaign (docs/uncertainty.md)

        seed = secrets.randbelow(2**31)
    site = site.model_copy(update={"seed": seed})
    staging = folder / "campaign"
    simulate(site, staging)
    # move the campaign into the folder itself (campaign.yaml and exports/ at the top)
    for p in staging.iterdir():
        p.rename(folder / p.name)
    staging.rmdir()
    (folder / MARKER).write_text("written by fieldcal demo; replaced by the next demo run\n")
    return folder, run(folder), site.seed


def fixed_tolerance_risks(report) -> list[tuple[str, float, float]]:
    """(PROCEDURE:STEP, the recipe's fixed limit mm, its false-fail probability) of each auto
    tolerance of a run: what the seed's fixed numbers would have risked here."""
    out = []
    for proc, steps in report.details.items():
        for sid, values in steps.items():
            d = ((values or {}).get("risk") or {}).get("recipe_default") if isinstance(values, dict) else None
            if d:
                out.append((f"{proc}:{sid}", d["limit_mm"], d["false_fail"]))
    return out
