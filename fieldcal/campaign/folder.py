"""The files and folders of a campaign folder (their names are a contract: campaign.yaml keys,
docs and scripts name them), and the first reading of campaign.yaml."""

from __future__ import annotations

from pathlib import Path

from fieldcal import yamlfile
from fieldcal.errors import RecipeError

MANIFEST = "campaign.yaml"     # the manifest (fieldcal/campaign/manifest.py)
STORE = "fieldcal.db"          # the campaign store (fieldcal/store)
REPORT_DIR = "reports"         # reports written by fieldcal report and batch --report


def read_manifest(folder) -> tuple[Path, dict, dict]:
    """(path, data, lines) of a campaign folder's campaign.yaml, read but not yet validated
    (fieldcal/campaign/manifest.py validates it; `campaign verify` needs only its name)."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not folder.is_dir():
        raise RecipeError("no such campaign folder", context=str(folder), hint="fieldcal campaign new DIR writes one")
    if not path.is_file():
        raise RecipeError(f"no {MANIFEST} in the campaign folder", context=str(folder),
                          hint="fieldcal campaign new DIR writes a commented template")
    data, lines = yamlfile.load(path)
    if not isinstance(data, dict):
        raise RecipeError("campaign.yaml must be a mapping (campaign, site, operator, instrument, procedures)",
                          context=f"{path}:1")
    return path, data, lines
