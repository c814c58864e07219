# fieldcal import profile: how to read a site's own export layout.
# Copy this file, edit it, and use it with:  fieldcal import FILE --profile my-site.yaml
# Every key is optional; command-line flags (--units, --angles, ...) override these values.
# Nothing a profile leaves out is guessed: missing units or angle conventions stop the import.

# Format of the files: auto, sa, faro, xyz, csv, xlsx or spherical.
format: csv

# Cell separator for text files: comma, semicolon, tab or space (leave out to detect it).
separator: semicolon

# Decimal mark: auto, point or comma. A decimal comma is only possible when the separator
# is not a comma (semicolon, tab, space).
decimal: comma

# Header row: auto (detect), yes (the first data line is a header) or no.
header: no

# Column map, one entry per cell from the left. Names: name, x, y, z, sx, sy, sz (per-point
# standard uncertainties), hz, v (zenith) or el (elevation), d, station, round, time,
# comment; skip (or -) ignores a cell.
columns: [name, x, y, z, sx, sy, sz, skip, comment]

# Length unit of coordinates, distances and sigmas: mm, m or in.
units: mm

# Spherical readings only: angle unit (deg, gon or rad), horizontal angle direction seen from
# above (ccw = counter-clockwise from +X, cw = clockwise), vertical angle convention
# (zenith: 0 = up; elevation: 0 = horizontal). See docs/methods.md §2.
# angles: deg
# hz: ccw
# vertical: zenith

# Station name for every observation (default: from the file: Device Position, SA frame,
# or the file name).
# station: ST1

# Excel only: read one sheet, and whether each sheet is a round or a station.
# sheet: Station 1
# sheets_as: round
