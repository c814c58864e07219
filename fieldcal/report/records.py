"""The record sheets: Fits, Observations, Audit and Signature (the last sheet)."""

from __future__ import annotations

import math

from fieldcal.report.workbook import INT, MM, Sheet
from fieldcal.store.audit import canonical_json

END_MARKER = "END OF REPORT"
SIGNATURE_LABELS = ("Report id", "Campaign", "Audit-chain head", "Supersedes", "Reason",
                    "Software", "Data as of (UTC)")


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


def fits(sh: Sheet, data) -> None:
    sh.title("Best fits: degrees of freedom, residuals, RMS, max and containment")
    all_fits = list(_fits_of(data))
    if not all_fits:
        sh.note("No best fit in this campaign.")
        return
    sh.caption("Fits (one row per round)")
    sh.header(["Procedure", "Step", "Method", "Round", "Points", "DOF", "Free parameters",
               "RMS", "Max |residual|", "Outcome", "Decision rule"])
    for s, m, f in all_fits:
        sh.line([s.procedure, s.id, m, f.get("round"), f.get("n_points"), f.get("dof"),
                 " ".join(f.get("free") or []), f.get("rms"), f.get("max"), f.get("outcome"),
                 f.get("rule", "")], [None, None, None, INT, INT, INT, None, MM, MM])
    sh.skip()
    sh.caption("Residuals per point (nominal - transformed measured, assembly frame)")
    sh.header(["Procedure", "Step", "Method", "Round", "Point", "dX", "dY", "dZ", "|e|"])
    for s, m, f in all_fits:
        for p, e in (f.get("residuals") or {}).items():
            norm = math.sqrt(sum(v * v for v in e)) if all(
                isinstance(v, (int, float)) for v in e) else None
            sh.line([s.procedure, s.id, m, f.get("round"), p, *e, norm],
                    [None, None, None, INT, None, MM, MM, MM, MM])
    sh.skip()
    sh.caption("Containment warnings (targets outside the convex hull of the fit points)")
    sh.header(["Procedure", "Step", "Target", "Outside by", "Warning"])
    n = 0
    for s in data.steps:
        for p, d in sorted((s.result.get("containment_outside_mm") or {}).items()):
            sh.line([s.procedure, s.id, p, d,
                     f"{p} lies {d:.1f} mm outside the hull of the fit points: its located "
                     "coordinates are extrapolated"])
            n += 1
    if not n:
        sh.note("none")
    sh.widths(26, 18, 16, 8, 8, 6, 22, 12, 14, 10, 60)


def observations(sh: Sheet, data) -> None:
    sh.title("Observations: every raw observation with its source file, line and SHA-256")
    sh.header(["Obs id", "Procedure", "Station", "Import", "Round", "Point", "X", "Y", "Z",
               "Source file", "Line", "Column", "File SHA-256", "Source text"])
    fmts = [INT, None, None, INT, INT, None, MM, MM, MM, None, INT, INT]
    names = data.raw_names
    imports = data.imports
    for o in data.observations:
        imp = imports.get(o.import_id)
        sha = imp.raw_sha256 if imp is not None else ""
        sh.line([o.id, o.procedure, o.station, o.import_id, o.round, o.point, o.x, o.y, o.z,
                 names.get(sha, ""), o.line, o.column, sha, o.text], fmts)
    sh.widths(8, 26, 10, 8, 7, 12, 14, 14, 14, 40, 7, 7, 66, 50)


def audit(sh: Sheet, data) -> None:
    sh.title(f"Audit trail (append-only, hash-chained) up to {data.basis_head}")
    sh.header(["Seq", "Time (UTC)", "Actor", "Action", "Detail", "Hash", "Previous hash"])
    for e in data.audit:
        sh.line([e.seq, e.created_at, e.actor, e.action, canonical_json(e.detail), e.hash,
                 e.prev_hash], [INT])
    sh.widths(6, 28, 12, 16, 80, 66, 66)


def signature(sh: Sheet, data, sigs: list[dict]) -> None:
    """The visible manifestation of the signatures made at report time, and the end marker.

    sigs : [{"meaning", "name", "signer", "key_id", "signed_at"}]
    """
    sh.title("Signature")
    for label, value in zip(SIGNATURE_LABELS,
                            (data.report_id, data.campaign, data.basis_head,
                             data.supersedes or "none", data.reason or "",
                             f"fieldcal {data.tool_version}", data.basis_time)):
        sh.line([label, value])
        sh.text(sh.row - 1, 1, label, bold=True)
    sh.skip()
    sh.caption("Electronic signatures made when this report was written")
    sh.header(["Meaning", "Printed name", "Signer id", "Key id", "Signed at (UTC)"])
    for s in sigs:
        sh.line([s["meaning"], s["name"], s["signer"], s["key_id"], s["signed_at"]])
    if not sigs:
        sh.note("none: this report was written unsigned")
    sh.skip()
    sh.note("The signatures are Ed25519 over this file's exact bytes, in the detached file "
            "REPORT.xlsx.sig.json (DSSE / in-toto). Signatures added later with fieldcal sign "
            "are in that file only, not on this sheet: check them all with fieldcal verify.")
    sh.skip()
    sh.text(sh.row, 1, f"{END_MARKER} {data.report_id}", bold=True)
    sh.row += 1
    sh.widths(22, 30, 16, 20, 30)
