"""Importers: tracker exports to observations with provenance (docs/formats.md).

    from fieldcal.io import read_export, ImportOptions
    result = read_export("out-r1.txt", ImportOptions(units="mm"))

The reading is fieldcal/io/reader.py; each family has its reader (sa, faro, delimited, xlsx),
sharing the column engine (columns) and the cell, number and unit rules (text, profiles).
"""

from fieldcal.io.observations import ImportResult, Observation, Provenance, Source
from fieldcal.io.profiles import FORMATS, PRESETS, ImportOptions, load_profile, parse_columns
from fieldcal.io.reader import read_alignment_matrix, read_export, read_exports

__all__ = [
    "FORMATS", "PRESETS", "ImportOptions", "ImportResult", "Observation", "Provenance", "Source",
    "load_profile", "parse_columns", "read_export", "read_exports", "read_alignment_matrix",
]
