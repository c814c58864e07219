"""Benchmark: import a 200,000-row CSV export; prints one JSON object.

rows, file bytes, seconds (best of 3, wall clock, read_export), peak traced memory during the
import and its ratio to the file size (tracemalloc, Python + numpy allocations).
Target (issue 3): at most 1 s and at most 10x the file size.

    python bench/bench_import.py [--rows 200000]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import tracemalloc

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from fieldcal.io import ImportOptions, read_export  # noqa: E402


def make_file(path: str, rows: int) -> None:
    rng = np.random.default_rng(7)
    xyz = rng.uniform(-20000, 20000, size=(rows, 3))
    sig = rng.uniform(0.005, 0.05, size=(rows, 3))
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write("name,x,y,z,sx,sy,sz\r\n")
        for i in range(rows):
            x, y, z = xyz[i]
            a, b, c = sig[i]
            fh.write(f"PT{i:06d},{x:.4f},{y:.4f},{z:.4f},{a:.4f},{b:.4f},{c:.4f}\r\n")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rows", type=int, default=200_000)
    args = parser.parse_args()
    opts = ImportOptions(units="mm")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "export.csv")
        make_file(path, args.rows)
        size = os.path.getsize(path)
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
        assert len(result) == args.rows
        t0 = time.perf_counter()
        ps = result.pointset(1)
        pointset_s = time.perf_counter() - t0
        from fieldcal.cli.imports import to_json

        t0 = time.perf_counter()
        text = json.dumps(to_json(result))
        json_s = time.perf_counter() - t0
    print(json.dumps({
        "benchmark": "import_csv", "rows": args.rows, "file_bytes": size,
        "seconds": round(min(times), 4), "seconds_all": [round(t, 4) for t in times],
        "peak_bytes": peak, "peak_memory_ratio": round(peak / size, 2),
        "pointset_seconds": round(pointset_s, 4), "points": len(ps),
        "json_output_seconds": round(json_s, 4), "json_bytes": len(text),
        "target": {"seconds": 1.0, "peak_memory_ratio": 10.0},
        "ok": min(times) <= 1.0 and peak / size <= 10.0,
    }))


if __name__ == "__main__":
    main()
