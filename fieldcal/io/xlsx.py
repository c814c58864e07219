"""Excel workbooks (.xlsx): a header row near the top, one sheet or all, sheets as rounds or
stations; title rows (merged or not) above the header are skipped.

Safety first (docs/formats.md, "What an import guarantees"): openpyxl must be using defusedxml, and the zip is
checked for member count, total uncompressed size and compression ratio before openpyxl
sees it. Workbooks are opened read-only with cached values (``data_only``), never formulas.
"""

from __future__ import annotations

import io
import zipfile
from operator import itemgetter

import numpy as np

from fieldcal.cellref import a1
from fieldcal.errors import FormatError, InputError
from fieldcal.io import xlsxsheet
from fieldcal.io.delimited import header_layout, stem
from fieldcal.io.observations import Table
from fieldcal.io.profiles import ImportOptions, unit_factor, units_hint
from fieldcal.io.text import parse_column
from fieldcal.io.xlsx_check import check_workbook

MAX_MEMBERS = 2_000
MAX_UNCOMPRESSED = 512 * 1024 * 1024
MAX_RATIO = 200.0
HEADER_SEARCH_ROWS = 30


def require_defusedxml() -> None:
    """Refuse to open workbooks unless openpyxl parses XML through defusedxml."""
    try:
        import defusedxml  # noqa: F401  (a presence check, at the first workbook)
        import openpyxl.xml  # lazy import: openpyxl only when a workbook is read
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
    except (zipfile.BadZipFile, ValueError, OSError, NotImplementedError) as exc:
        # (NotImplementedError: a central directory that asks for a newer zip version)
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
            ratio = info.file_size / max(info.compress_size, 1)
            raise FormatError(f"zip member {info.filename!r} is compressed {ratio:.0f}:1 "
                              f"(limit {MAX_RATIO:.0f}:1): refusing a possible zip bomb", context=path)


def _text(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)


class Columns:
    """A sheet's data rows as columns (from :class:`fieldcal.io.xlsxsheet.Regular`): their row
    numbers and one list of values per sheet column, every row as long as the others."""

    def __init__(self, numbers: list[int], columns: list[list]):
        self.numbers, self.columns = numbers, columns

    def __len__(self) -> int:
        return len(self.numbers)

    def pairs(self) -> list:
        """The rows as read_sheet gives them otherwise: [(row_number, [values])]."""
        return list(zip(self.numbers, map(list, zip(*self.columns))))


def read_sheet(rows, sheet: str, path: str, opts: ImportOptions):
    """One sheet's rows (from row 1, as ``iter_rows(values_only=True)`` gives them, or a
    :class:`fieldcal.io.xlsxsheet.Regular`): (roles, unit, rows as [(row_number, [values])]
    or the same rows as :class:`Columns`) or None without a header."""
    regular, rows = rows, iter(rows)
    for number, values in enumerate(rows, 1):
        if number > HEADER_SEARCH_ROWS:
            return None
        cells = [_text(v) for v in values]
        head = header_layout(cells) if opts.header != "no" else None
        if head is not None or (opts.columns is not None and any(cells)):
            roles = opts.columns or head[0]
            start = number + 1 if head or opts.header == "yes" else number
            if type(regular) is xlsxsheet.Regular and start > number and number <= len(regular.head) \
                    and all(v.count(None) == len(v) for v in regular.head[number:]) \
                    and not any(None in c for c in regular.columns):
                # every data row is one of the rows read column-wise, none of them empty
                return roles, head[1] if head else None, Columns(regular.numbers, regular.columns)
            data = [] if start > number else [(number, list(values))]
            data += [(n, v if type(v) is list else list(v)) for n, v in enumerate(rows, number + 1)
                     if v.count(None) != len(v)]
            return roles, head[1] if head else None, data
    return None


def _sheets(raw: bytes, path: str, opts: ImportOptions, proven: dict | None = None):
    """[(sheet, read_sheet(...))] of the chosen sheets with a header.

    The sheet XML is read directly (fieldcal.io.xlsxsheet) when it has the simple form every
    common writer produces; any other workbook is read by openpyxl (docs/startup-and-import.md).
    """

    try:
        book = xlsxsheet.open_book(raw)
        book.proven = proven
        names = book.sheetnames
        if opts.sheet is not None and opts.sheet not in names:
            raise InputError(f"no sheet {opts.sheet!r}", context=path, hint=f"sheets: {', '.join(names)}")
        chosen = [opts.sheet] if opts.sheet else names
        return [(s, r) for s in chosen if (r := read_sheet(book.rows(s), s, path, opts)) is not None]
    except xlsxsheet.Unsupported:
        pass
    require_defusedxml()
    import openpyxl  # lazy import: openpyxl only for sheets the direct reader leaves to it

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
                r = read_sheet(wb[s].iter_rows(min_row=1, values_only=True), s, path, opts)
            except FormatError:
                raise
            except Exception as exc:  # noqa: BLE001 - what check_workbook cannot foresee
                raise FormatError(f"the sheet cannot be read ({type(exc).__name__}: "
                                  f"{str(exc)[:120]})", context=f"{path}[{s}]") from None
            if r is not None:
                found.append((s, r))
        return found
    finally:
        wb.close()


def read_xlsx(raw: bytes, path: str, opts: ImportOptions):
    check_zip(raw, path)
    proven = check_workbook(raw, path)  # every sheet's cells, before any reader parses them
    found = _sheets(raw, path, opts, proven)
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


_NUMBER_TYPES = frozenset((int, float))
_SIGMA_EMPTY = frozenset((int, float, type(None)))
_NAME_TYPES = frozenset((str, int, float, bool))


def _fast_columns(data, index):
    """(names, numbers (n, 6) with NaN for absent sigmas) of a clean sheet in one pass per
    column, or None when some cell needs the row-by-row check (which names it)."""
    if type(data) is Columns:  # the columns as the sheet reader gave them
        width, none = len(data.columns), [None] * len(data)
        get = {r: data.columns[i] if i < width else none for r, i in index.items()}
    else:
        rows = list(map(itemgetter(1), data))
        try:  # every row long enough: each column in one C-level pass
            get = {r: list(map(itemgetter(i), rows)) for r, i in index.items()}
        except IndexError:
            get = {r: [values[i] if i < len(values) else None for values in rows] for r, i in index.items()}
    names = get["name"]
    kinds = set(map(type, names))
    if kinds == {str}:
        names = [v.strip() for v in names]
    elif kinds <= _NAME_TYPES:  # numbered points (101, 102 ...): as the row-by-row reading names them
        names = [_text(v).strip() for v in names]
    else:
        return None
    if "" in names:
        return None
    nums = np.full((len(data), 6), np.nan)
    for k, role in enumerate(("x", "y", "z", "sx", "sy", "sz")):
        col = get.get(role)
        if col is None:
            continue
        kinds = set(map(type, col))
        if k < 3 and not kinds <= _NUMBER_TYPES:
            return None
        if k >= 3 and not kinds <= _SIGMA_EMPTY:
            return None
        try:
            vals = np.array([np.nan if v is None else v for v in col] if type(None) in kinds else col, dtype=float)
        except OverflowError:  # an integer too large for a double: the row check reports it
            return None
        bad = ~np.isfinite(vals)
        if k < 3 and bad.any():  # an infinite coordinate: the row check names its cell
            return None
        if bad.any() and any(v is not None and not np.isfinite(float(v)) for v in col):
            return None  # an infinite sigma (not an empty cell): the row check names it
        vals[bad] = np.nan
        nums[:, k] = vals
    return names, nums, get


def _table(found, path: str, opts: ImportOptions, factor: float) -> Table:
    names, xyz, sig, lines, stations, rounds, sheets = [], [], [], [], [], [], []
    raw: list[tuple[dict, dict, int]] = []  # per sheet: cell values by role, role -> column, first row
    any_sigma = False
    for k, (sheet, (roles, _, data)) in enumerate(found, 1):
        index = {r: i for i, r in enumerate(roles) if r != "skip"}
        if not {"name", "x", "y", "z"} <= set(index):
            raise FormatError("the sheet needs name, x, y, z columns", context=f"{path}[{sheet}]")
        any_sigma |= any(r in index for r in ("sx", "sy", "sz"))
        fast = _fast_columns(data, index)
        if fast is None:
            data = data.pairs() if type(data) is Columns else data
            sheet_names, nums, get = _row_by_row(data, index, sheet, path, opts)
        else:
            sheet_names, nums, get = fast
        n = len(data)
        names.extend(sheet_names)
        xyz.append(nums[:, :3])
        sig.append(nums[:, 3:])
        lines.extend(data.numbers if type(data) is Columns else (row for row, _ in data))
        sheets.extend([sheet] * n)
        stations.extend([opts.station or (sheet if opts.sheets_as == "station" else _stem(path))] * n)
        rounds.extend([k if opts.sheets_as == "round" and len(found) > 1 else 1] * n)
        raw.append((get, index, n))
    explicit = np.asarray(rounds) if len(found) > 1 and opts.sheets_as == "round" else None
    fields = ("x", "y", "z") + (("sx", "sy", "sz") if any_sigma else ())
    starts = np.cumsum([0] + [n for _, _, n in raw])

    def locate(i: int, f: str):
        part = int(np.searchsorted(starts, i, side="right")) - 1
        get, index, _ = raw[part]
        if f not in index:
            return (lines[i], 0, "")
        return (lines[i], index[f] + 1, _text(get[f][i - int(starts[part])]))

    table = Table(names, np.concatenate(xyz).reshape(-1, 3) * factor if xyz else np.zeros((0, 3)),
                  np.asarray(lines), stations,
                  np.concatenate(sig).reshape(-1, 3) * factor if any_sigma else None, explicit,
                  sheets=sheets, fields=fields, locate=locate)
    return table


def _row_by_row(data, index, sheet: str, path: str, opts: ImportOptions):
    """The cell-by-cell reading: the first bad cell (row order, then name, x, y, z, sigmas)
    stops the import naming ``file[sheet]!cell``."""
    names, nums = [], []
    for row, values in data:
        def where(role, row=row):
            return f"{path}[{sheet}]!{a1(row, index[role] + 1)}"
        get = {r: (values[i] if i < len(values) else None) for r, i in index.items()}
        name = _text(get["name"]).strip()
        if not name:
            raise FormatError("empty point name", context=where("name"))
        out = []
        for role in ("x", "y", "z", "sx", "sy", "sz"):
            v = get.get(role)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                fv = float(v)  # a Python int may exceed int64: numpy needs the float
                if not np.isfinite(fv):  # e.g. <v>1e400</v>: as a delimited export says it
                    raise FormatError(f"expected a finite number for '{role}', found {_text(v)!r}",
                                      context=where(role))
                out.append(fv)
            elif role in ("sx", "sy", "sz") and (v is None or _text(v).strip() == ""):
                out.append(np.nan)
            else:
                out.append(parse_column([_text(v)], role, lambda _i, r=role: where(r),
                                        decimal="comma" if opts.decimal == "comma" else "point")[0])
        names.append(name)
        nums.append(out)
    get = {r: [values[i] if i < len(values) else None for _, values in data] for r, i in index.items()}
    return names, np.asarray(nums, dtype=float).reshape(-1, 6), get


def _stem(path: str) -> str:
    return stem(path)
