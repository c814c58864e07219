"""The reader: one export (or several, rounds in order) detected, read by its family's reader
and checked for plausible units, as one ImportResult (docs/formats.md). The package
(fieldcal/io/__init__.py) re-exports its names:

    from fieldcal.io import read_export, ImportOptions
    result = read_export("out-r1.txt", ImportOptions(units="mm"))
    result.format, result.reason, result.units, result.warnings
    result.pointset(round=1)            # fieldcal.points.PointSet, mm
    result.observations[0].provenance("y")   # file, sha256, line, column, text
    result.files[0].raw                 # the bytes as read, for the store

Formats: sa, faro, xyz (Metrolog), csv (incl. V-STARS), xlsx, spherical; see ``sniff``.
The file bytes are read once; nothing from a file is imported if any cell is bad.
"""

from __future__ import annotations

import hashlib
import importlib
from dataclasses import fields, replace

import numpy as np

from fieldcal.errors import FieldcalError, FormatError, InputError
from fieldcal.io import delimited, faro, sa, sniff, text
from fieldcal.io.faro import read_alignment_matrix as _read
from fieldcal.io.observations import ImportResult, SourceFile, Table, build_result, with_warnings
from fieldcal.io.profiles import PRESETS, ImportOptions, check

_PRESET_FOR = {"faro": "faro", "xyz": "metrolog"}
SMALL_SPAN_MM = 20.0
LARGE_SPAN_MM = 500_000.0


def read_alignment_matrix(path: str) -> np.ndarray:
    """FARO CAM2 alignment export as a (4, 4) array (rotation, translation in mm)."""

    return _read(path)


def _fill(opts: ImportOptions, preset: ImportOptions) -> ImportOptions:
    """``opts`` with the preset's values wherever ``opts`` leaves a field at its default."""
    default = ImportOptions()
    values = {f.name: getattr(preset, f.name) for f in fields(ImportOptions)
              if getattr(opts, f.name) == getattr(default, f.name) and f.name != "profile"}
    return replace(opts, **values)


def _read_one(path: str, opts: ImportOptions):
    raw = text.read_bytes(path)
    if not raw or raw.isspace():  # (not raw.strip(): that copies the whole file)
        raise FormatError("no points in the file: it is empty", context=str(path), hint="export the points again")
    fmt, why, vstars = opts.format, "", False
    tf = None
    if fmt != "xlsx" and raw[:4] != b"PK\x03\x04":
        tf = text.decode(path, raw)
    if fmt == "auto":
        fmt, why, vstars = sniff.detect(tf, raw, str(path))
    elif fmt != "xlsx" and tf is None:
        raise FormatError(f"this is a zip/xlsx file, not a {fmt} text export", context=str(path),
                          hint="use --format xlsx")
    if vstars:
        if opts.units is None:
            why += f"; {sniff.VSTARS_ASSUMED}"
        opts = _fill(opts, PRESETS["vstars"])
    elif fmt in _PRESET_FOR:
        opts = _fill(opts, PRESETS[_PRESET_FOR[fmt]])
    opts = replace(opts, format=fmt)
    if fmt == "xlsx":
        table, units, reason = _read_xlsx(raw, str(path), opts)
    else:
        reader = _reader(fmt)
        table, units, reason = reader(tf, opts)
    if why and fmt == "spherical":  # the convention the reader decided belongs in the summary too
        _, cut, vert = reason.partition("; vertical angle:")
        why += f"{cut}{vert}"
    return SourceFile(str(path), _sha(raw, tf), raw), table, units, fmt, why or reason


def _read_xlsx(raw: bytes, path: str, opts: ImportOptions):
    # fieldcal.io.xlsx (zipfile, the XML checks and their compiled patterns) is loaded with the
    # first workbook, as fieldcal.store loads its classes: a text export does not need it
    # (docs/startup-and-import.md)
    return importlib.import_module("fieldcal.io.xlsx").read_xlsx(raw, path, opts)


def _sha(raw: bytes, tf) -> str:
    if tf is not None:
        return tf.sha256

    return hashlib.sha256(raw).hexdigest()


def _reader(fmt: str):
    return {"sa": sa.read_sa, "faro": faro.read_faro, "xyz": delimited.read_xyz, "csv": delimited.read_csv,
            "spherical": delimited.read_spherical}[fmt]


def read_export(path: str, options: ImportOptions | None = None, **flags) -> ImportResult:
    """Read one export (one file = rounds by repetition of names)."""
    return read_exports([path], options, **flags)


def read_exports(paths, options: ImportOptions | None = None, **flags) -> ImportResult:
    """Read several exports; each file continues the rounds of its stations (files in order)."""
    opts = check((options or ImportOptions()).merged(**flags))
    paths = [str(p) for p in paths]
    if not paths:
        raise InputError("no files to import", hint="name one or more export files")
    parts, formats, units, reasons, frames, reader_warnings = [], [], [], [], [], []
    for path in paths:
        try:
            f, table, used, fmt, why = _read_one(path, opts)
        except FieldcalError as exc:  # every message about a file names it
            if not exc.context:
                exc.context = str(path)
            raise
        parts.append((f, table, _where(f.path, table)))
        formats.append(fmt)
        units.append(used)
        reasons.append(why)
        frames.append(table.frame)
        reader_warnings.extend(getattr(table, "warnings", ()))
    result = build_result(
        "+".join(dict.fromkeys(formats)), "+".join(dict.fromkeys(units)), "; ".join(dict.fromkeys(reasons)),
        parts, frame=frames[0] if len(set(frames)) == 1 else "")
    return with_warnings(result, tuple(reader_warnings) + tuple(_plausibility(result)))


def _where(path: str, table: Table):
    return lambda i: f"{path}:{int(table.lines[i])}"


def _plausibility(result: ImportResult) -> list[str]:
    """Warnings for spans that look like a unit mistake (values in m read as mm, or the reverse)."""
    out = []
    stations = result.station_names()
    if len(stations) == 1:  # the usual case: no per-row work
        groups = {stations[0]: slice(None)}
    else:
        labels = np.array(result.stations)
        groups = {st: np.flatnonzero(labels == st) for st in stations}
    for station, idx in groups.items():
        if (len(result) if isinstance(idx, slice) else len(idx)) < 3:
            continue
        xyz = result.xyz[idx]
        # per coordinate: a reduction along the rows of an (N, 3) array costs 20x more
        span = float(np.max([np.ptp(xyz[:, j]) for j in range(3)]))
        if 0 < span < SMALL_SPAN_MM:
            out.append(f"station {station!r}: the points span only {span:.3g} mm, read as {result.units}: "
                       f"were the values in metres or inches? (--units)")
        elif span > LARGE_SPAN_MM:
            out.append(f"station {station!r}: the points span {span / 1000:.3g} m, read as {result.units}: "
                       f"were the values in mm? (--units)")
    return out
