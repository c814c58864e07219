"""Excel workbooks (.xlsx): a header row near the top, one sheet or all, sheets as rounds or
stations; title rows (merged or not) above the header are skipped.

Safety first (quality.md, "Bad input"): openpyxl must be using defusedxml, and the zip is
checked for member count, total uncompressed size and compression ratio before openpyxl
sees it. Workbooks are opened read-only with cached values (``data_only``), never formulas.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np

from fieldcal.errors import FormatError, InputError
from fieldcal.io.delimited import header_layout, units_hint
from fieldcal.io.observations import Table
from fieldcal.io.profiles import ImportOptions, unit_factor
from fieldcal.io.text import parse_column

MAX_MEMBERS = 2_000
MAX_UNCOMPRESSED = 512 * 1024 * 1024
MAX_RATIO = 200.0
HEADER_SEARCH_ROWS = 30


def require_defusedxml() -> None:
    """Refuse to open workbooks unless openpyxl parses XML through defusedxml."""
    try:
        import defusedxml  # noqa: F401
        import openpyxl.xml
    except ImportError:
        raise InputError("Excel import needs the defusedxml package", hint="pip install defusedxml") from None
    if not getattr(openpyxl.xml, "DEFUSEDXML", False):
        raise InputError("openpyxl is not using defusedxml: refusing to parse a workbook",
                         hint="install defusedxml and unset OPENPYXL_DEFUSEDXML=False")


def check_zip(raw: bytes, path: str) -> None:
    """Reject archives that are not zips, or too many members, too big or too compressed."""
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as zf:
            infos = zf.infolist()
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise FormatError(f"not a valid .xlsx workbook ({exc})", context=path) from None
    if len(infos) > MAX_MEMBERS:
        raise FormatError(f"workbook has {len(infos)} zip members (limit {MAX_MEMBERS}): refusing a possible zip bomb",
                          context=path)
    total = sum(i.file_size for i in infos)
    if total > MAX_UNCOMPRESSED:
        raise FormatError(f"workbook unpacks to {total} bytes (limit {MAX_UNCOMPRESSED}): refusing a possible zip bomb",
                          context=path)
    for info in infos:
        if info.file_size > 1_000_000 and info.file_size > MAX_RATIO * max(info.compress_size, 1):
            raise FormatError(f"zip member {info.filename!r} is compressed {info.file_size / max(info.compress_size, 1):.0f}:1 "
                              f"(limit {MAX_RATIO:.0f}:1): refusing a possible zip bomb", context=path)


def _text(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)


def _ref(row: int, col: int) -> str:
    letters = ""
    while col:
        col, rem = divmod(col - 1, 26)
        letters = chr(65 + rem) + letters
    return f"{letters}{row}"


def read_sheet(ws, sheet: str, path: str, opts: ImportOptions):
    """One sheet: (roles, unit, rows as [(row_number, [values])]) or None without a header."""
    rows = ws.iter_rows(min_row=1, values_only=True)
    for number, values in enumerate(rows, 1):
        if number > HEADER_SEARCH_ROWS:
            return None
        cells = [_text(v) for v in values]
        head = header_layout(cells) if opts.header != "no" else None
        if head is not None or (opts.columns is not None and any(cells)):
            roles = opts.columns or head[0]
            start = number + 1 if head or opts.header == "yes" else number
            data = [] if start > number else [(number, list(values))]
            data += [(n, list(v)) for n, v in enumerate(rows, number + 1) if any(c is not None for c in v)]
            return roles, head[1] if head else None, data
    return None


def read_xlsx(raw: bytes, path: str, opts: ImportOptions):
    from fieldcal.io.xlsx_check import check_workbook

    require_defusedxml()
    check_zip(raw, path)
    check_workbook(raw, path)  # every sheet's cells, before any reader parses them
    import openpyxl

    try:
        wb = openpyxl.load_workbook(io.BytesIO(raw), read_only=True, data_only=True)
    except Exception as exc:  # noqa: BLE001 - openpyxl raises many kinds on a broken file
        raise FormatError(f"cannot open the workbook ({type(exc).__name__})", context=path) from None
    try:
        names = wb.sheetnames
        if opts.sheet is not None and opts.sheet not in names:
            raise InputError(f"no sheet {opts.sheet!r}", context=path, hint=f"sheets: {', '.join(names)}")
        chosen = [opts.sheet] if opts.sheet else names
        found = []
        for s in chosen:
            try:
                r = read_sheet(wb[s], s, path, opts)
            except FormatError:
                raise
            except Exception as exc:  # noqa: BLE001 - what check_workbook cannot foresee
                raise FormatError(f"the sheet cannot be read ({type(exc).__name__}: "
                                  f"{str(exc)[:120]})", context=f"{path}[{s}]") from None
            if r is not None:
                found.append((s, r))
    finally:
        wb.close()
    if not found:
        raise FormatError("no sheet has a header row with name, x, y, z columns", context=path,
                          hint="check --sheet, or give --columns name,x,y,z")
    units = {u for _, (_, u, _) in found if u}
    if len(units) > 1:
        raise FormatError(f"sheets state different units: {', '.join(sorted(units))}", context=path)
    file_units = next(iter(units), None)
    if opts.units and file_units and unit_factor(opts.units) != unit_factor(file_units):
        raise InputError(f"the workbook states {file_units} but {opts.units} was asked for", context=path)
    used = opts.units or file_units or opts.default_units
    if used is None:
        raise InputError("the workbook does not state its units", context=path, hint=units_hint())
    return _table(found, path, opts, unit_factor(used)), used, \
        f"Excel workbook: header row on {len(found)} sheet{'s' if len(found) > 1 else ''}"


def _table(found, path: str, opts: ImportOptions, factor: float) -> Table:
    names, xyz, sig, lines, stations, rounds, sheets, cells = [], [], [], [], [], [], [], []
    any_sigma = False
    for k, (sheet, (roles, _, data)) in enumerate(found, 1):
        index = {r: i for i, r in enumerate(roles) if r != "skip"}
        if not {"name", "x", "y", "z"} <= set(index):
            raise FormatError("the sheet needs name, x, y, z columns", context=f"{path}[{sheet}]")
        any_sigma |= any(r in index for r in ("sx", "sy", "sz"))
        for row, values in data:
            def where(role, row=row):
                return f"{path}[{sheet}]!{_ref(row, index[role] + 1)}"
            get = {r: (values[i] if i < len(values) else None) for r, i in index.items()}
            name = _text(get["name"]).strip()
            if not name:
                raise FormatError("empty point name", context=where("name"))
            nums = []
            for role in ("x", "y", "z", "sx", "sy", "sz"):
                v = get.get(role)
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    fv = float(v)  # a Python int may exceed int64: numpy needs the float
                    nums.append(fv if np.isfinite(fv) else np.nan)
                elif role in ("sx", "sy", "sz") and (v is None or _text(v).strip() == ""):
                    nums.append(np.nan)
                else:
                    nums.append(parse_column([_text(v)], role, lambda _i, r=role: where(r),
                                             decimal="comma" if opts.decimal == "comma" else "point")[0])
            names.append(name)
            xyz.append(nums[:3])
            sig.append(nums[3:])
            lines.append(row)
            sheets.append(sheet)
            cells.append({r: (row, index[r] + 1, _text(get[r])) for r in ("x", "y", "z", "sx", "sy", "sz") if r in index})
            stations.append(opts.station or (sheet if opts.sheets_as == "station" else _stem(path)))
            rounds.append(k if opts.sheets_as == "round" and len(found) > 1 else 1)
    explicit = np.asarray(rounds) if len(found) > 1 and opts.sheets_as == "round" else None
    fields = ("x", "y", "z") + (("sx", "sy", "sz") if any_sigma else ())
    table = Table(names, np.asarray(xyz, dtype=float).reshape(-1, 3) * factor, np.asarray(lines), stations,
                  np.asarray(sig).reshape(-1, 3) * factor if any_sigma else None, explicit, sheets=sheets,
                  fields=fields, locate=lambda i, f: cells[i].get(f, (lines[i], 0, "")))
    return table


def _stem(path: str) -> str:
    from fieldcal.io.delimited import stem

    return stem(path)
