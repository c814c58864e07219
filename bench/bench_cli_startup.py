"""Start-up time of `fieldcal --help` and `fieldcal --version` (issue 2 target: median <= 0.15 s).

Prints one JSON object. The reference is `python -c "import typer"` in the same run.
Usage: python bench/bench_cli_startup.py [--repeat 21]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time


def median_wall(cmd: list[str], repeat: int) -> dict:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "n": repeat}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=21)
    args = ap.parse_args()
    exe = shutil.which("fieldcal", path=os.path.dirname(sys.executable)) or shutil.which("fieldcal")
    fc = [exe] if exe else [sys.executable, "-m", "fieldcal"]
    heavy = subprocess.run(
        [sys.executable, "-c", "import sys; from fieldcal.cli import main; main(['--help']);"
         "print('\\n'.join(m for m in ('numpy','scipy','openpyxl') if m in sys.modules))"],
        capture_output=True, text=True,
    ).stdout
    result = {
        "benchmark": "cli_startup",
        "target_median_s": 0.15,
        "python": sys.version.split()[0],
        "fieldcal_help": median_wall(fc + ["--help"], args.repeat),
        "fieldcal_version": median_wall(fc + ["--version"], args.repeat),
        "reference_import_typer": median_wall([sys.executable, "-c", "import typer"], args.repeat),
        "heavy_modules_loaded_by_help": [m for m in heavy.split("\n")[-5:] if m in ("numpy", "scipy", "openpyxl")],
    }
    result["pass"] = max(result["fieldcal_help"]["median_s"], result["fieldcal_version"]["median_s"]) <= 0.15
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
