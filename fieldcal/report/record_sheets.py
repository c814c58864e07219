"""The record sheets: Fits, Imports, Observations, Audit and Signature (the last sheet).

Observations and Audit are streamed (openpyxl write-only): their rows go to the file as they
are read from the store, so memory does not grow with the campaign (docs/report.md).
"""

from __future__ import annotations

import math

from fieldcal.report.book import Book
from fieldcal.report.layout import Print
from fieldcal.report.workbook import INT, MM, MM_COORD, Sheet
from fieldcal.store.audit import canonical_json

END_MARKER = "END OF REPORT"
SIGNATURE_LABELS = ("Report id", "Campaign", "Audit-chain head", "Supersedes", "Reason",
                    "Software", "Data as of (UTC)")

FITS_WIDTHS = (20, 16, 14, 7, 10, 13, 13, 13, 13, 23)  # landscape: 142 units


def _fits_of(data):
    """(procedure, step, method, fit dict) for every best fit in the campaign."""
    for s in data.steps:
        if s.kind in ("locate", "transfer"):
            for f in s.result.get("fits") or []:
                yield s, "", f
        elif s.kind == "consistency":
            for m, mv in (s.result.get("methods") or {}).items():
                for f in mv.get("fits") or []:
                    yield s, m, f


def has_fits(data) -> bool:
    return next(iter(_fits_of(data)), None) is not None


def _excluded(s, method: str) -> set[str]:
    res = s.result
    if method:
        res = (res.get("methods") or {}).get(method, {})
    return set(res.get("excluded") or ()) | set(s.result.get("excluded") or ())


def fits(sh: Sheet, data) -> None:
    sh.widths(*FITS_WIDTHS)
    sh.title("Best fits: degrees of freedom, residuals, RMS, max and containment")
    all_fits = list(_fits_of(data))
    sh.caption("Fits, one row per round (RMS and max |residual| in mm; DOF = 3 x points - "
               "free parameters)")
    sh.header(["Procedure", "Step", "Method", "Round", "Points", "DOF", "RMS",
               "Max |residual|", "Outcome", "Free parameters"])
    for s, m, f in all_fits:
        sh.line([s.procedure, s.id, m, f.get("round"), f.get("n_points"), f.get("dof"),
                 f.get("rms"), f.get("max"), _mark(f.get("outcome")), " ".join(f.get("free") or [])],
                [None, None, None, INT, INT, INT, MM, MM], outcome=f.get("outcome"), wrap=(1, 10))
    sh.skip()
    sh.caption("Decision rule of each fitting step")
    spans = ((1, 1), (2, 2), (3, 3), (4, 10))
    sh.theader(["Procedure", "Step", "Method", "Decision rule"], spans)
    seen = set()
    for s, m, f in all_fits:
        if (s.procedure, s.id, m) not in seen:
            seen.add((s.procedure, s.id, m))
            sh.tline([s.procedure, s.id, m, f.get("rule", "")], spans)
    sh.skip()
    sh.caption("Residuals per point: transformed measured minus nominal, assembly frame (mm); "
               "points excluded from a fit still get residuals and are marked")
    hdr = sh.header(["Procedure", "Step", "Method", "Round", "Point", "dX", "dY", "dZ", "|e|",
                     "Note"])
    sh.repeat = (hdr, hdr)  # the long table: its header on every page after
    for s, m, f in all_fits:
        excl = _excluded(s, m)
        for p, e in (f.get("residuals") or {}).items():
            norm = math.sqrt(sum(v * v for v in e)) if all(
                isinstance(v, (int, float)) for v in e) else None
            sh.line([s.procedure, s.id, m, f.get("round"), p, *e, norm,
                     "EXCLUDED from the fit" if p in excl else ""],
                    [None, None, None, INT, None, MM, MM, MM, MM], wrap=(1, 10),
                    outcome="warn" if p in excl else None)
    sh.skip()
    sh.caption("Containment warnings: targets outside the convex hull of the fit points (their "
               "located coordinates are extrapolated)")
    spans = ((1, 1), (2, 2), (3, 5), (6, 6), (7, 10))
    sh.theader(["Procedure", "Step", "Target", "Outside by", "Warning"], spans)
    n = 0
    for s in data.steps:
        for p, d in sorted((s.result.get("containment_outside_mm") or {}).items()):
            sh.tline([s.procedure, s.id, p, d, f"{p} lies {d:.1f} mm outside the hull of the "
                      "fit points: its located coordinates are extrapolated"], spans,
                     [None, None, None, '0.0" mm"'], outcome="warn")
            n += 1
    if not n:
        sh.tline(["none", "", "", "", ""], spans)


def _mark(outcome) -> str:
    o = str(outcome or "")
    return o.upper() if o in ("fail", "warn", "error") else o


IMPORT_WIDTHS = (7, 20, 9, 7, 11, 7, 33, 48)  # landscape: 142 units


def imports(sh: Sheet, data) -> None:
    """One row per current import: where its observations came from (file and SHA-256)."""
    sh.widths(*IMPORT_WIDTHS)
    sh.title("Imports: the raw file of every import, by name and SHA-256")
    sh.note("Each observation on the Observations sheet names its import; the raw files are "
            "kept byte for byte in the campaign store under their SHA-256.")
    hdr = sh.header(["Import", "Procedure", "Station", "Round", "Format", "Units", "Source file",
                     "File SHA-256"])
    sh.repeat = (hdr, hdr)
    for i in sorted(data.imports):
        imp = data.imports[i]
        sh.line([imp.id, imp.procedure, imp.station, imp.round, imp.fmt, imp.units,
                 data.raw_names.get(imp.raw_sha256, ""), imp.raw_sha256], [INT, None, None, INT],
                wrap=(2, 7, 8))


OBS_WIDTHS = (7, 17, 8, 7, 7, 10, 13, 13, 13, 6, 5, 31)  # landscape: 137 units
OBS_HEAD = ["Obs id", "Procedure", "Station", "Import", "Round", "Point", "X", "Y", "Z",
            "Line", "Col.", "Source text"]
OBS_FMTS = [INT, None, None, INT, INT, None, MM_COORD, MM_COORD, MM_COORD, INT, INT, None]


def observation_sheet_titles(n: int, max_rows: int, name: str = "Observations") -> list[str]:
    """The titles the Observations table takes (3 head rows a sheet)."""
    per = max_rows - 3
    k = max(1, -(-n // per))
    return [name] + [f"{name} ({i})" for i in range(2, k + 1)]


def observations(book: Book, data, max_rows: int) -> list[str]:
    total = data.n_observations

    def head(sh: Sheet, part: int) -> None:
        sh.title("Observations: every raw observation (station frame, mm) with its import and "
                 "source line" + (f" (continued, part {part})" if part > 1 else ""))
        sh.row = 2
        sh.note(f"{total} observations; X, Y, Z as exported, in the station's frame; the "
                "import's file and SHA-256 are on the Imports sheet.")
        sh.header(OBS_HEAD)

    def rows():
        for o in data.observations:
            yield [o.id, o.procedure, o.station, o.import_id, o.round, o.point, o.x, o.y, o.z,
                   o.line, o.column, o.text]

    return book.stream("Observations", Print("landscape"), head, OBS_WIDTHS, rows(), OBS_FMTS,
                       max_rows, wrap=(2, 3, 6, 12))


AUDIT_WIDTHS = (6, 15, 12, 14, 53, 21, 21)  # landscape: 142 units
DETAIL_CHUNK = 1500  # characters of an entry's detail per printed row (longer: continued)


def audit(book: Book, data, max_rows: int) -> list[str]:
    def head(sh: Sheet, part: int) -> None:
        sh.title(f"Audit trail (append-only, hash-chained) up to {data.basis_head}")
        sh.row = 2
        sh.note("Each entry's hash covers its content and the previous entry's hash. A long "
                "detail goes on in the rows below it, marked (continued).")
        sh.header(["Seq", "Time (UTC)", "Actor", "Action", "Detail", "Hash", "Previous hash"])

    def rows():
        for e in data.audit:
            text = canonical_json(e.detail)
            chunks = [text[i:i + DETAIL_CHUNK] for i in range(0, len(text), DETAIL_CHUNK)] or [""]
            yield [e.seq, e.created_at, e.actor, e.action, chunks[0], e.hash, e.prev_hash]
            for k, c in enumerate(chunks[1:], start=2):
                yield [None, None, None, f"(continued {k}/{len(chunks)})", c]

    return book.stream("Audit", Print("landscape"), head, AUDIT_WIDTHS, rows(),
                       [INT, None, None, None, None, None, None], max_rows,
                       wrap=range(1, 8))


SIGNATURE_WIDTHS = (22, 26, 14, 18, 16)  # portrait: 96 units


def signature(sh: Sheet, data, sigs: list[dict]) -> None:
    """The visible manifestation of the signatures made at report time, and the end marker.

    sigs : [{"meaning", "name", "signer", "key_id", "signed_at"}]
    """
    sh.widths(*SIGNATURE_WIDTHS)
    sh.title("Signature")
    for label, value in zip(SIGNATURE_LABELS,
                            (data.report_id, data.campaign, data.basis_head,
                             data.supersedes or "none", data.reason or "",
                             f"fieldcal {data.tool_version}", data.basis_time)):
        sh.kv(label, value)
    sh.skip()
    sh.caption("Electronic signatures made when this report was written")
    sh.header(["Meaning", "Printed name", "Signer id", "Key id", "Signed at (UTC)"])
    for s in sigs:
        sh.line([s["meaning"], s["name"], s["signer"], s["key_id"], s["signed_at"]],
                wrap=(1, 2, 3, 4, 5))
    if not sigs:
        sh.note("none: this report was written unsigned")
    sh.skip()
    sh.note("The signatures are Ed25519 over this file's exact bytes, in the detached file "
            "REPORT.xlsx.sig.json (DSSE / in-toto). Signatures added later with fieldcal sign "
            "are in that file only, not on this sheet: check them all with fieldcal verify.")
    sh.skip()
    sh.text(sh.row, 1, f"{END_MARKER} {data.report_id}", bold=True)
    sh.row += 1
