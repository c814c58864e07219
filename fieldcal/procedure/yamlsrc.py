"""Kept so older imports work: the YAML loader lives in :mod:`fieldcal.yamlfile`."""

from fieldcal.yamlfile import line_of, load, load_text, load_with_sha, pydantic_error

__all__ = ["line_of", "load", "load_text", "load_with_sha", "pydantic_error"]
