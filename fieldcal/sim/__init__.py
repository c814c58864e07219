"""Simulated campaigns: a site description becomes exports in real layouts plus campaign.yaml."""
