"""Tracker exports to observations, with provenance. Never computes."""
