"""Campaigns: a folder with campaign.yaml (the manifest) and fieldcal.db (the store)."""
