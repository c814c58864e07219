"""The files and folders of a campaign folder (their names are a contract: campaign.yaml keys,
docs and scripts name them)."""

MANIFEST = "campaign.yaml"     # the manifest (fieldcal/campaign/manifest.py)
STORE = "fieldcal.db"          # the campaign store (fieldcal/store)
REPORT_DIR = "reports"         # reports written by fieldcal report and batch --report
