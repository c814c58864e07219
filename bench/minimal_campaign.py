"""The baseline of bench_batch.py: a minimal hand-written script doing a demo campaign's
essential work, with no fieldcal code (numpy, PyYAML, openpyxl and cryptography only).

Per campaign folder: parse the exports (SA text, FARO CAM2, CSV, xlsx, Metrolog), build the
external field (level + TB1/TB2 frame per round, mean of rounds), the three inner fields
(multipoint best fit, two points + level, two stations with a transfer), locate the
consistency stations and compare inside with outside; apply the same acceptances (fit RMS and
max, round repeatability, containment of the targets, consistency mean and all-measurement
tolerances); write one xlsx
with openpyxl (summary, fields, consistency with a chart, fits, observations) and sign its
bytes with Ed25519 (one key per process). It knows only the demo recipes' defaults.

    python bench/minimal_campaign.py DIR... [--json]    # prints one JSON object per run

Its numbers are compared with fieldcal's by bench_batch.py (fields and consistency, mm).
"""

from __future__ import annotations

import hashlib
import io
import json
import sys
from pathlib import Path

import numpy as np
import yaml

ORIGIN = [3000.0, 0.0, 5000.0]
DEFAULTS = {"outer_ers": ["ERS1", "ERS2", "ERS3", "ERS4"], "inner_ers": ["ERS5", "ERS6", "ERS7", "ERS8"],
            "check_points": ["P1", "P2", "P3", "P4"], "direction_points": ["TB1", "TB2"], "origin": ORIGIN,
            "fit_rms_tol_mm": 0.05, "fit_max_tol_mm": 0.10, "mean_tol_mm": 0.10, "all_tol_mm": 0.15,
            "methods": ["multipoint", "two-point-level", "two-station"]}
ROUND_TOL = {"external-field": 0.05}  # the others: 0.10 mm
WARN = 0.8


# ------------------------------------------------------------------ exports -> rounds


def _by_repetition(rows):
    rounds: list[dict] = []
    for name, xyz in rows:
        for r in rounds:
            if name not in r:
                r[name] = xyz
                break
        else:
            rounds.append({name: xyz})
    return rounds


def read_export(path: Path) -> list[dict]:
    """Rounds of {point: xyz} (mm) from one export file."""
    if path.suffix == ".xlsx":
        from openpyxl import load_workbook

        wb = load_workbook(path, read_only=True, data_only=True)
        out = []
        for ws in wb.worksheets:
            pts = {}
            for row in ws.iter_rows(min_row=4, values_only=True):
                if row and row[0] is not None:
                    pts[str(row[0])] = np.array(row[1:4], dtype=float)
            out.append(pts)
        wb.close()
        return out
    text = path.read_text(encoding="utf-8")
    rows = []
    if path.suffix == ".xyz":  # Metrolog name;x;y;z;;;; (decimal comma possible)
        for line in text.splitlines():
            if line.strip():
                c = line.split(";")
                rows.append((c[0], np.array([float(v.replace(",", ".")) for v in c[1:4]])))
    elif path.suffix == ".csv":  # name,x,y,z with a header
        for line in text.splitlines()[1:]:
            if line.strip():
                c = line.split(",")
                rows.append((c[0], np.array([float(v) for v in c[1:4]])))
    elif text.startswith("//"):  # SpatialAnalyzer: collection, group, point, x, y, z
        for line in text.splitlines():
            if line.strip() and not line.startswith("//"):
                c = [v.strip() for v in line.split(",")]
                rows.append((c[2], np.array([float(v) for v in c[3:6]])))
    else:  # FARO CAM2: TAB separated, header, thousands separators
        lines = [ln for ln in text.splitlines() if ln.strip()]
        head = [h.strip() for h in lines[0].split("\t")]
        i_id, i_x = head.index("Feature"), head.index("x")
        for line in lines[1:]:
            c = [v.strip() for v in line.split("\t")]
            rows.append((c[i_id], np.array([float(v.replace(",", "")) for v in c[i_x:i_x + 3]])))
    return _by_repetition(rows)


def station_rounds(folder: Path, entry: dict) -> list[dict]:
    rounds = []
    for rel in entry["exports"]:
        rounds += read_export(folder / rel)
    return rounds


def up_of(entry: dict):
    if entry.get("levelled"):
        return np.array([0.0, 0.0, 1.0])
    if "level" in entry and "up" in entry["level"]:
        u = np.array(entry["level"]["up"], dtype=float)
        return u / np.linalg.norm(u)
    return None


# ------------------------------------------------------------------ geometry


def level_frame(up, tb1, tb2, origin):
    """R, t of T_assembly_from_station: z = up, x = horizontal TB1 -> TB2, M = origin."""
    d = tb2 - tb1
    h = d - np.dot(d, up) * up
    x = h / np.linalg.norm(h)
    R = np.vstack([x, np.cross(up, x), up])
    return R, np.asarray(origin) - R @ ((tb1 + tb2) / 2)


def kabsch(a, b):
    """R, t minimising sum |b - (R a + t)|^2 (equal weights)."""
    ac, bc = a.mean(axis=0), b.mean(axis=0)
    U, _, Vt = np.linalg.svd((a - ac).T @ (b - bc))
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, bc - R @ ac


def xyz(r: dict, names) -> np.ndarray:
    return np.array([r[n] for n in names])


class Checks:
    def __init__(self):
        self.outcomes, self.fits = [], []

    def fit(self, what, k, a, b, P):
        R, t = kabsch(a, b)
        res = b - (a @ R.T + t)
        norms = np.linalg.norm(res, axis=1)
        rms, mx = float(np.sqrt(np.mean(norms ** 2))), float(norms.max())
        o = "fail" if rms > P["fit_rms_tol_mm"] or mx > P["fit_max_tol_mm"] else \
            "warn" if rms > WARN * P["fit_rms_tol_mm"] or mx > WARN * P["fit_max_tol_mm"] else "pass"
        self.outcomes.append(o)
        self.fits.append((what, k, rms, mx, o))
        return R, t

    def contained(self, hull, targets):
        """Containment (Abbe): a warning when a target is outside the tetrahedron of the four
        fit points (the demo's fit sets have four)."""
        if len(hull) != 4:
            return
        M = (hull[1:] - hull[0]).T
        lam = np.linalg.solve(M, (targets - hull[0]).T).T
        inside = np.all(lam >= -1e-9, axis=1) & (lam.sum(axis=1) <= 1 + 1e-9)
        if not inside.all():
            self.outcomes.append("warn")

    def average(self, per_round, tol):
        arr = np.stack(per_round)
        mean = arr.mean(axis=0)
        dev = float(np.abs(arr - mean).max())
        self.outcomes.append("fail" if dev > tol else "warn" if dev > WARN * tol else "pass")
        return mean


def campaign(folder: Path) -> dict:
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    man = yaml.load((folder / "campaign.yaml").read_text(encoding="utf-8"), Loader=loader)
    procs = {p["run"]: p for p in man["procedures"]}
    ck = Checks()
    observations = []

    def P(run):
        return {**DEFAULTS, **(procs[run].get("parameters") or {})}

    def rounds(run, st):
        entry = procs[run]["stations"][st]
        rs = station_rounds(folder, entry)
        for k, r in enumerate(rs, start=1):
            observations.extend((run, st, k, n, *v) for n, v in r.items())
        return rs, up_of(entry)

    fields = {}
    p = P("external-field")
    rs, up = rounds("external-field", "OUT")
    tb1, tb2 = p["direction_points"]
    per = []
    for r in rs:
        R, t = level_frame(up, r[tb1], r[tb2], p["origin"])
        per.append(xyz(r, p["outer_ers"]) @ R.T + t)
    fields["external"] = dict(zip(p["outer_ers"], ck.average(per, ROUND_TOL["external-field"])))

    p = P("inner-field-multipoint")
    rs, _ = rounds("inner-field-multipoint", "IN")
    nominal = xyz(fields["external"], p["outer_ers"])
    per = []
    for k, r in enumerate(rs, start=1):
        R, t = ck.fit("multipoint", k, xyz(r, p["outer_ers"]), nominal, p)
        per.append(xyz(r, p["inner_ers"]) @ R.T + t)
        ck.contained(nominal, per[-1])
    fields["inner/multipoint"] = dict(zip(p["inner_ers"], ck.average(per, 0.10)))

    p = P("inner-field-two-point-level")
    rs, up = rounds("inner-field-two-point-level", "IN")
    tb1, tb2 = p["direction_points"]
    per = []
    for r in rs:
        R, t = level_frame(up, r[tb1], r[tb2], p["origin"])
        per.append(xyz(r, p["inner_ers"]) @ R.T + t)
    fields["inner/two-point-level"] = dict(zip(p["inner_ers"], ck.average(per, 0.10)))

    p = P("inner-field-two-station")
    ra, _ = rounds("inner-field-two-station", "A")
    rb, up = rounds("inner-field-two-station", "B")
    tb1, tb2 = p["direction_points"]
    per = []
    for k, (a, b) in enumerate(zip(ra, rb), start=1):
        R, t = ck.fit("two-station transfer", k, xyz(a, p["inner_ers"]), xyz(b, p["inner_ers"]), p)
        tb1_in_b = R @ a[tb1] + t
        R2, t2 = level_frame(up, tb1_in_b, b[tb2], p["origin"])
        per.append(xyz(b, p["inner_ers"]) @ R2.T + t2)
    fields["inner/two-station"] = dict(zip(p["inner_ers"], ck.average(per, 0.10)))

    p = P("consistency-check")
    ro, _ = rounds("consistency-check", "OUT")
    ri, _ = rounds("consistency-check", "IN")
    nominal = xyz(fields["external"], p["outer_ers"])
    out_rounds = []
    for k, r in enumerate(ro, start=1):
        R, t = ck.fit("consistency outside", k, xyz(r, p["outer_ers"]), nominal, p)
        out_rounds.append(xyz(r, p["check_points"]) @ R.T + t)
        ck.contained(nominal, out_rounds[-1])
    ck.average(out_rounds, 0.10)
    outside = np.stack(out_rounds)
    consistency = {}
    for m in p["methods"]:
        fld = fields["inner/" + m]
        nominal = xyz(fld, p["inner_ers"])
        in_rounds = []
        for k, r in enumerate(ri, start=1):
            R, t = ck.fit(f"consistency {m}", k, xyz(r, p["inner_ers"]), nominal, p)
            in_rounds.append(xyz(r, p["check_points"]) @ R.T + t)
        inside = np.stack(in_rounds)
        mean_diff = inside.mean(axis=0) - outside.mean(axis=0)
        both = np.concatenate([outside, inside])
        max_diff = both.max(axis=0) - both.min(axis=0)
        ok = (np.abs(mean_diff) <= p["mean_tol_mm"]) & (max_diff <= p["all_tol_mm"])
        ck.outcomes.append("pass" if ok.all() else "fail")
        consistency[m] = {n: {"mean_diff": mean_diff[i].tolist(), "max_diff": max_diff[i].tolist()}
                          for i, n in enumerate(p["check_points"])}
    order = {"pass": 0, "warn": 1, "fail": 2}
    verdict = max(ck.outcomes, key=order.get)
    return {"folder": str(folder), "campaign": man["campaign"], "verdict": verdict,
            "fields": {f: {n: v.tolist() for n, v in pts.items()} for f, pts in fields.items()},
            "consistency": consistency, "fits": ck.fits, "observations": observations}


# ------------------------------------------------------------------ report and signature


def workbook_bytes(res: dict) -> bytes:
    from openpyxl import Workbook
    from openpyxl.chart import BarChart, Reference

    wb = Workbook()
    ws = wb.active
    ws.title = "Summary"
    for row in (("Campaign", res["campaign"]), ("Verdict", res["verdict"].upper()), ("Folder", res["folder"])):
        ws.append(row)
    ws = wb.create_sheet("Fields")
    ws.append(["Field", "Point", "X (mm)", "Y (mm)", "Z (mm)"])
    for f, pts in res["fields"].items():
        for n, v in pts.items():
            ws.append([f, n, *v])
    ws = wb.create_sheet("Consistency")
    ws.append(["Method", "Point", "mean dx", "mean dy", "mean dz", "max dx", "max dy", "max dz"])
    for m, pts in res["consistency"].items():
        for n, v in pts.items():
            ws.append([m, n, *v["mean_diff"], *v["max_diff"]])
    chart = BarChart()
    chart.add_data(Reference(ws, min_col=3, min_row=1, max_col=5, max_row=ws.max_row), titles_from_data=True)
    ws.add_chart(chart, "J2")
    ws = wb.create_sheet("Fits")
    ws.append(["Fit", "Round", "RMS (mm)", "max (mm)", "outcome"])
    for row in res["fits"]:
        ws.append(list(row))
    ws = wb.create_sheet("Observations")
    ws.append(["Procedure", "Station", "Round", "Point", "X (mm)", "Y (mm)", "Z (mm)"])
    for row in res["observations"]:
        ws.append([row[0], row[1], row[2], row[3], float(row[4]), float(row[5]), float(row[6])])
    buf = io.BytesIO()
    wb.save(buf)
    return buf.getvalue()


def main(argv: list[str]) -> None:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    key = Ed25519PrivateKey.generate()  # one key per process (fieldcal unlocks one per worker)
    out = []
    for d in argv:
        folder = Path(d)
        res = campaign(folder)
        data = workbook_bytes(res)
        (folder / "minimal-report.xlsx").write_bytes(data)
        sig = key.sign(data)
        (folder / "minimal-report.xlsx.sig").write_bytes(sig)
        out.append({"folder": d, "verdict": res["verdict"], "sha256": hashlib.sha256(data).hexdigest(),
                    "fields": res["fields"], "consistency": res["consistency"]})
    print(json.dumps({"campaigns": out}))


if __name__ == "__main__":
    main(sys.argv[1:])
