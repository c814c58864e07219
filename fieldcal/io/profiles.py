"""Import options and profiles: named presets plus a site's own layouts in YAML.

A profile states what a file does not: the format, separator, decimal mark, units, angle
unit, horizontal-angle direction, vertical-angle convention and the column layout.
Command-line flags override the profile; nothing here is guessed.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields, replace

from fieldcal import yamlfile
from fieldcal.errors import InputError, RecipeError
from fieldcal.io.text import read_bytes

FORMATS = ("auto", "sa", "faro", "xyz", "csv", "xlsx", "spherical")
# The one table of length units every reader accepts (exports, profiles, --units, distance and
# station tables, layout YAML): mm per unit. See docs/formats.md, "Units".
UNITS_MM = {"mm": 1.0, "millimeter": 1.0, "millimeters": 1.0, "millimetre": 1.0, "millimetres": 1.0,
            "m": 1000.0, "meter": 1000.0, "meters": 1000.0, "metre": 1000.0, "metres": 1000.0,
            "cm": 10.0, "um": 1e-3, "\u00b5m": 1e-3, "\u03bcm": 1e-3, "micron": 1e-3, "microns": 1e-3,
            "in": 25.4, "inch": 25.4, "inches": 25.4, "ft": 304.8, "feet": 304.8}
CANONICAL_UNITS = {1.0: "mm", 1000.0: "m", 10.0: "cm", 1e-3: "um", 25.4: "in", 304.8: "ft"}
ANGLES_RAD = {"deg": math.pi / 180, "degrees": math.pi / 180, "gon": math.pi / 200,
              "grad": math.pi / 200, "rad": 1.0, "radians": 1.0}
# a unit in a header cell: "X (mm)", "x [mm]" (any word), or "x_mm" / "distance m" (a known unit)
_UNIT_BRACKETS = re.compile(r"^(.*?)\s*[\(\[]\s*([^\W\d_]+)\s*[\)\]]\s*$")
_UNIT_SUFFIX = re.compile(r"^(.*?\S)[_\s]+(" + "|".join(
    re.escape(u) for u in sorted({*UNITS_MM, *ANGLES_RAD}, key=len, reverse=True)) + r")$", re.I)
COLUMN_NAMES = ("name", "x", "y", "z", "sx", "sy", "sz", "hz", "v", "el", "d",
                "station", "round", "time", "comment", "skip")
SEPARATORS = {",": ",", "comma": ",", ";": ";", "semicolon": ";", "tab": "\t", "\t": "\t",
              "space": None, "whitespace": None}
UNITS_HINT = "state the units: --units mm|m|in (or units: in the import profile)"


@dataclass(frozen=True)
class ImportOptions:
    """How to read an export. ``None`` means: from the file, else stop and ask."""

    format: str = "auto"
    units: str | None = None
    angles: str | None = None
    hz: str | None = None  # ccw | cw
    vertical: str | None = None  # zenith | elevation
    columns: tuple[str, ...] | None = None
    separator: str | None = None  # one of SEPARATORS' keys
    decimal: str = "auto"  # auto | point | comma
    header: str = "auto"  # auto | yes | no
    sheet: str | None = None
    sheets_as: str = "round"  # round | station
    station: str | None = None
    default_units: str | None = None  # used for plain point tables when nothing is stated
    profile: str = ""

    def merged(self, **flags) -> ImportOptions:
        """These options with every flag that is not None replacing the profile's value."""
        return replace(self, **{k: v for k, v in flags.items() if v is not None})


PRESETS: dict[str, ImportOptions] = {
    "sa": ImportOptions(format="sa", profile="sa"),
    "faro": ImportOptions(format="faro", units="mm", profile="faro"),
    "metrolog": ImportOptions(format="xyz", units="mm", separator=";", profile="metrolog"),
    "csv": ImportOptions(format="csv", profile="csv"),
    "xlsx": ImportOptions(format="xlsx", profile="xlsx"),
    "spherical": ImportOptions(format="spherical", profile="spherical"),
    "vstars": ImportOptions(format="csv", units="mm", separator=",", header="no",
                            columns=("name", "x", "y", "z", "sx", "sy", "sz", "skip"), profile="vstars"),
}


def unit_factor(units: str, context: str = "") -> float:
    """mm per unit for ``units`` (``mm``, ``m``, ``in`` ...)."""
    key = units.strip().lower().strip("[]()")
    if key not in UNITS_MM:
        raise InputError(f"unknown length unit {units!r}", context=context, hint=UNITS_HINT)
    return UNITS_MM[key]


def split_unit(header_cell: str) -> tuple[str, str | None]:
    """``(name, unit)`` of a header cell: ``'X (mm)'``, ``'sigma [um]'``, ``'distance_m'`` ->
    ``('X', 'mm')`` ...; ``(cell, None)`` when it states no unit. The unit is not checked here
    (:func:`unit_factor` does, so an unknown one is named in the error)."""
    text = header_cell.strip()
    m = _UNIT_BRACKETS.match(text) or _UNIT_SUFFIX.match(text)
    return (m.group(1).strip(), m.group(2)) if m else (text, None)


def angle_factor(angles: str, context: str = "") -> float:
    key = angles.strip().lower()
    if key not in ANGLES_RAD:
        raise InputError(f"unknown angle unit {angles!r}", context=context, hint="--angles deg|gon|rad")
    return ANGLES_RAD[key]


def parse_columns(spec, context: str = "") -> tuple[str, ...]:
    """``'name,x,y,z,skip,sx'`` (or a list) to a checked column tuple ('' and '-' mean skip)."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out = []
    for item in items:
        col = str(item).strip().lower() or "skip"
        col = "skip" if col == "-" else col
        if col not in COLUMN_NAMES:
            raise InputError(f"unknown column {item!r} in the column map", context=context,
                             hint=f"columns are: {', '.join(COLUMN_NAMES)}")
        if col != "skip" and col in out:
            raise InputError(f"column {col!r} given twice in the column map", context=context)
        out.append(col)
    if "name" not in out:
        raise InputError("the column map has no 'name' column", context=context)
    return tuple(out)


_CHOICES = {"format": FORMATS, "hz": ("ccw", "cw"), "vertical": ("zenith", "elevation"),
            "decimal": ("auto", "point", "comma"), "header": ("auto", "yes", "no"),
            "sheets_as": ("round", "station")}


def check(options: ImportOptions, context: str = "") -> ImportOptions:
    """Validate choices and units of ``options`` (flags and profiles alike)."""
    for key, allowed in _CHOICES.items():
        value = getattr(options, key)
        if value is not None and value not in allowed:
            raise InputError(f"{key} must be one of {', '.join(allowed)}, not {value!r}", context=context)
    for key in ("units", "default_units"):
        if getattr(options, key) is not None:
            unit_factor(getattr(options, key), context)
    if options.angles is not None:
        angle_factor(options.angles, context)
    if options.separator is not None and options.separator not in SEPARATORS:
        raise InputError(f"unknown separator {options.separator!r}", context=context,
                         hint="separator: comma, semicolon, tab or space")
    return options


def load_profile(name_or_path: str) -> ImportOptions:
    """A preset by name (sa, faro, metrolog, csv, xlsx, spherical, vstars) or a YAML profile."""
    if name_or_path in PRESETS:
        return PRESETS[name_or_path]
    raw = read_bytes(name_or_path)
    try:
        data, key_lines, _ = yamlfile.load_bytes(raw, name_or_path)
    except RecipeError as exc:
        raise InputError("the import profile is not valid YAML", context=exc.context,
                         hint=exc.message.removeprefix("not valid YAML: ")) from None
    if not isinstance(data, dict):
        raise InputError("the import profile must be a mapping of keys to values", context=name_or_path,
                         hint="copy templates/import-profile.yaml and edit it")
    lines = {path[0]: line for path, line in key_lines.items() if len(path) == 1}
    known = {f.name for f in fields(ImportOptions)} - {"default_units"}
    values = {}
    for key, value in data.items():
        where = f"{name_or_path}:{lines.get(key, 1)}"
        if key not in known:
            raise InputError(f"unknown key {key!r} in the import profile", context=where,
                             hint=f"keys: {', '.join(sorted(known))}")
        if key == "columns" and value is not None:
            value = parse_columns(value, where)
        elif isinstance(value, bool):  # YAML 1.1 reads yes/no as booleans
            value = "yes" if value else "no"
        elif value is not None and not isinstance(value, str):
            value = str(value)
        values[key] = value
        check(replace(ImportOptions(), **{key: value}), where)
    values.setdefault("profile", name_or_path)
    return replace(ImportOptions(), **values)


def units_label(factor: float) -> str:
    return CANONICAL_UNITS.get(factor, f"{factor:g} mm")


def units_hint() -> str:
    return "state the units: --units mm|m|in, a profile with units:, or a header like 'x (mm)'"
