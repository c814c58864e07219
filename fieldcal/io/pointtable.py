"""Point tables for ``fieldcal fit``: any importable export, first round, as a PointSet.

A plain ``name,x,y,z`` table (with or without a header) states no units; the fit issue
promises mm for those, so ``default_units="mm"`` applies when neither the file, the
profile nor ``units`` says otherwise. Formats with their own units (SpatialAnalyzer AXES
line, headers like ``x (m)``) are converted to mm as usual.
"""

from __future__ import annotations

from fieldcal.errors import FormatError
from fieldcal.io import ImportOptions, load_profile, read_export


def load_point_table(path: str, fmt: str = "auto", units: str | None = None, *, default_units: str | None = "mm",
                     round: int | None = None, station: str | None = None, profile: str | None = None,
                     **flags):
    """Read ``path`` with the importers and return one round of one station as a PointSet (mm).

    path          : any export :func:`fieldcal.io.read_export` reads
    fmt           : ``auto`` or a format name (sa, faro, xyz, csv, xlsx, spherical)
    units         : the file's length unit when it does not state one
    default_units : the unit assumed for files that state none (plain tables: mm)
    round, station: which observations; a file holding several rounds (or stations) needs them
    flags         : further :class:`fieldcal.io.ImportOptions` fields (columns, angles, hz ...)
    """

    base = load_profile(profile) if profile else ImportOptions()
    opts = base.merged(format=None if fmt == "auto" and base.format != "auto" else fmt, units=units,
                       default_units=default_units, **flags)
    try:
        result = read_export(path, opts)
    except FormatError as exc:
        plain = "cannot tell the format" in exc.message or (
            "more than one format" in exc.message and "csv" in exc.hint)
        if fmt != "auto" or not plain:
            raise
        result = read_export(path, opts.merged(format="csv"))  # a plain table: read it as one
    rounds = result.rounds_of(station) if len(result.station_names()) <= 1 or station else []
    if round is None:
        if len(rounds) > 1:
            raise FormatError(
                f"the file holds {len(rounds)} rounds (repeated point names); a fit takes one",
                context=path, hint=f"choose one with --round {', '.join(map(str, rounds))}")
        round = rounds[0] if rounds else 1
    return result.pointset(round=round, station=station)
