"""Benchmark: import of large exports; prints one JSON object.

Part 1 (library, as before): ``read_export`` of a 200,000-row CSV: best of 3 wall seconds,
peak traced memory (tracemalloc) and its ratio to the file size. Target: <= 1 s, <= 10x.

Part 2 (whole commands, as a user waits for them): ``fieldcal import FILE --units mm --csv
OUT`` as a process for CSV, SpatialAnalyzer, Metrolog (decimal comma) and FARO CAM2 (thousands
separators) exports of ``--rows`` rows, and an xlsx export of ``--xlsx-rows`` rows. Beside them,
in the same run, a minimal stdlib script (csv module: read, float, write name,x,y,z) on the
CSV file. Target: each text format <= 0.6 s; xlsx >= 100k rows/s (rows over the command's
seconds minus the seconds of ``fieldcal import`` of a 3-row file, i.e. without start-up).
Figures on a loaded machine are inflated; the baseline shows by how much.

    python bench/bench_import.py [--rows 200000] [--xlsx-rows 100000] [--repeat 3]

Each command's figures are the best (and median) of ``--repeat`` runs, wall seconds and the
CPU seconds (user + system) of the child; the load average is printed at start and end.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from fieldcal.io import ImportOptions, read_export  # noqa: E402

BASELINE = r"""
import csv, sys
with open(sys.argv[1], newline="") as fh, open(sys.argv[2], "w", newline="") as out:
    r = csv.reader(fh)
    w = csv.writer(out, lineterminator="\n")
    next(r)
    w.writerow(["name", "x", "y", "z"])
    for row in r:
        w.writerow([row[0], repr(float(row[1])), repr(float(row[2])), repr(float(row[3]))])
"""


def _data(rows: int):
    rng = np.random.default_rng(7)
    return rng.uniform(-20000, 20000, size=(rows, 3)), rng.uniform(0.005, 0.05, size=(rows, 3))


def make_csv(path: str, rows: int) -> None:
    xyz, sig = _data(rows)
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write("name,x,y,z,sx,sy,sz\r\n")
        for i in range(rows):
            x, y, z = xyz[i]
            a, b, c = sig[i]
            fh.write(f"PT{i:06d},{x:.4f},{y:.4f},{z:.4f},{a:.4f},{b:.4f},{c:.4f}\r\n")


def make_sa(path: str, rows: int) -> None:
    xyz, _ = _data(rows)
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write("// SpatialAnalyzer SA 2022.2.0624.7 ( x64 )\n"
                 "// Points Relative to Coordinate Frame 'Frames::Station 3 (instrument)'\n"
                 "// AXES = CARTESIAN: X,  Y,  Z (mm)\n// Collection,  Group,  Point,  X,  Y,  Z\n\n")
        for i in range(rows):
            x, y, z = xyz[i]
            fh.write(f"HULL BLOCK 3,  outer ERS round 1,  PT{i:06d},  {x:.6f},  {y:.6f},  {z:.6f}\n")


def make_metrolog(path: str, rows: int) -> None:
    xyz, _ = _data(rows)
    with open(path, "w", encoding="utf-8", newline="") as fh:
        for i in range(rows):
            x, y, z = xyz[i]
            fh.write(f"PT{i:06d};{x:.3f};{y:.3f};{z:.3f};;;;\r\n".replace(".", ","))


def make_faro(path: str, rows: int) -> None:
    xyz, _ = _data(rows)
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write("Enabled\tFeature\tID\tx       \ty         \tz         \ti\tj\tk\tDev From Fit\t"
                 "Device Position  \tProbe\tDevice Name\r\n")
        for i in range(rows):
            x, y, z = xyz[i]
            fh.write(f"Checked\tF{i:06d}   \t1 \t{x:,.4f}\t{y:,.4f}\t{z:,.4f}\t \t \t \t11.1949     \t"
                     f"Device Position 1\t38.1 \tV20003907682\r\n")


def make_xlsx(path: str, rows: int) -> None:
    from openpyxl import Workbook

    xyz, _ = _data(rows)
    wb = Workbook(write_only=True)
    ws = wb.create_sheet("Points")
    ws.append(["Point", "X", "Y", "Z"])
    for i in range(rows):
        ws.append([f"PT{i:06d}", *(round(float(v), 4) for v in xyz[i])])
    wb.save(path)


def _env() -> dict:
    e = dict(os.environ)
    e.pop("PYTHONDONTWRITEBYTECODE", None)  # as an installed package runs: bytecode cached
    return e


def wall(cmd: list[str], repeat: int) -> dict:
    """Wall seconds and CPU seconds (user + system of the child) of ``repeat`` runs."""
    times, cpus = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env())
        _, status, usage = os.wait4(proc.pid, 0)
        times.append(time.perf_counter() - t0)
        cpus.append(usage.ru_utime + usage.ru_stime)
        err = proc.stderr.read().decode(errors="replace")
        proc.stderr.close()
        if os.waitstatus_to_exitcode(status) != 0:
            raise SystemExit(f"{' '.join(cmd)} failed: {err.strip()}")
    return {"min_s": round(min(times), 4), "median_s": round(statistics.median(times), 4),
            "all_s": [round(t, 4) for t in times], "cpu_min_s": round(min(cpus), 4)}


def library_part(tmp: str, rows: int) -> dict:
    path = os.path.join(tmp, "lib.csv")
    make_csv(path, rows)
    size = os.path.getsize(path)
    opts = ImportOptions(units="mm")
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        result = read_export(path, opts)
        times.append(time.perf_counter() - t0)
        del result
    tracemalloc.start()
    result = read_export(path, opts)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert len(result) == rows
    t0 = time.perf_counter()
    ps = result.pointset(1)
    pointset_s = time.perf_counter() - t0
    from fieldcal.cli.imports import to_json

    t0 = time.perf_counter()
    text = json.dumps(to_json(result))
    json_s = time.perf_counter() - t0
    return {"benchmark": "import_csv", "rows": rows, "file_bytes": size,
            "seconds": round(min(times), 4), "seconds_all": [round(t, 4) for t in times],
            "peak_bytes": peak, "peak_memory_ratio": round(peak / size, 2),
            "pointset_seconds": round(pointset_s, 4), "points": len(ps),
            "json_output_seconds": round(json_s, 4), "json_bytes": len(text),
            "target": {"seconds": 1.0, "peak_memory_ratio": 10.0},
            "ok": min(times) <= 1.0 and peak / size <= 10.0}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rows", type=int, default=200_000)
    parser.add_argument("--xlsx-rows", type=int, default=100_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--skip-library", action="store_true")
    args = parser.parse_args()
    exe = shutil.which("fieldcal", path=os.path.dirname(sys.executable))
    fc = [exe] if exe else [sys.executable, "-m", "fieldcal"]
    out: dict = {"caveat": "wall clock on a shared machine: compare with the baseline of this run",
                 "load_avg_start": [round(v, 2) for v in os.getloadavg()]}
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_library:
            out.update(library_part(tmp, args.rows))
        files = {}
        for name, make, ext, rows in (("csv", make_csv, "csv", args.rows), ("sa", make_sa, "txt", args.rows),
                                      ("metrolog", make_metrolog, "xyz", args.rows),
                                      ("faro", make_faro, "txt", args.rows),
                                      ("xlsx", make_xlsx, "xlsx", args.xlsx_rows)):
            files[name] = (os.path.join(tmp, f"big-{name}.{ext}"), rows)
            make(files[name][0], rows)
        tiny = os.path.join(tmp, "tiny.csv")
        with open(tiny, "w") as fh:
            fh.write("name,x,y,z\nP1,1,2,3\nP2,4,5,6\nP3,7,8,10\n")
        target = os.path.join(tmp, "out.csv")
        commands: dict = {
            "baseline_stdlib_csv": wall([sys.executable, "-c", BASELINE, files["csv"][0], target], args.repeat),
            "fieldcal_3_rows": wall(fc + ["import", tiny, "--units", "mm", "--csv", target], args.repeat),
        }
        for name, (path, rows) in files.items():
            r = wall(fc + ["import", path, "--units", "mm", "--csv", target], args.repeat)
            r["rows"] = rows
            r["rows_per_s"] = round(rows / r["min_s"])
            if name == "xlsx":
                net = r["min_s"] - commands["fieldcal_3_rows"]["min_s"]
                r["rows_per_s_without_startup"] = round(rows / net) if net > 0 else None
                cpu = r["cpu_min_s"] - commands["fieldcal_3_rows"]["cpu_min_s"]
                r["cpu_rows_per_s_without_startup"] = round(rows / cpu) if cpu > 0 else None
                r["target_rows_per_s"] = 100_000
                r["ok"] = (r["rows_per_s_without_startup"] or 0) >= 100_000
            else:
                r["target_s"] = 0.6
                r["ok"] = r["min_s"] <= 0.6
                r["ratio_to_baseline"] = round(r["min_s"] / commands["baseline_stdlib_csv"]["min_s"], 2)
                r["cpu_ratio_to_baseline"] = round(r["cpu_min_s"] / commands["baseline_stdlib_csv"]["cpu_min_s"], 2)
            commands[name] = r
        out["commands"] = commands
    out["load_avg_end"] = [round(v, 2) for v in os.getloadavg()]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
