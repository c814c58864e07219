"""Start-up and single-command times as a user waits for them; prints one JSON object.

Measured as processes (wall clock median and CPU seconds, user + system, of the child):
- ``fieldcal --help``, ``--version`` and ``--help`` of every command and sub-command
  (target: each median <= 0.15 s), and which heavy modules ``--help`` loads (none);
- ``fieldcal verify`` of the demo's signed report with its keyring (target <= 0.15 s);
- a fresh ``fieldcal run`` of the demo campaign (exports and campaign.yaml copied into an empty
  folder each time; target <= 0.35 s);
- ``fieldcal import FILE --units mm --csv OUT`` of a 3-row CSV: the start-up part of the import
  target (200,000 rows in at most 0.6 s; bench/bench_import.py times the rows);
- beside them, in the same run, ``python -c "import typer"``, ``python -c "import fieldcal.cli"``
  (typer and the root of the CLI: what every command costs before its own module) and
  ``python -c pass``.

Python's bytecode cache is used as an installed package uses it: ``PYTHONDONTWRITEBYTECODE`` is
removed from the children's environment and every command runs once before it is timed. On a
shared machine figures are inflated; compare with the references of the same run.

With ``--instructions`` (needs valgrind) it also counts the instructions each of a few of
these commands executes (callgrind, ``PYTHONHASHSEED=0``): unlike times these do not move
with the load of a shared machine, so two versions can be compared run by run.

Usage: python bench/bench_cli_startup.py [--repeat 11] [--quick] [--instructions]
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

HEAVY = ("numpy", "scipy", "openpyxl", "pydantic")


def env() -> dict:
    e = dict(os.environ)
    e.pop("PYTHONDONTWRITEBYTECODE", None)
    return e


def measure(cmd: list[str], repeat: int, prepare=None, ok=(0,)) -> dict:
    walls, cpus = [], []
    for i in range(repeat + 1):  # the first run warms the bytecode and file caches
        if prepare:
            prepare()
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env())
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        err = proc.stderr.read().decode(errors="replace")
        proc.stderr.close()
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode not in ok:
            raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}: {err.strip()[-500:]}")
        if i:
            walls.append(wall)
            cpus.append(usage.ru_utime + usage.ru_stime)
    return {"median_s": round(statistics.median(walls), 4), "min_s": round(min(walls), 4),
            "cpu_median_s": round(statistics.median(cpus), 4), "n": repeat}


def instructions(cmd: list[str]) -> int | None:
    """Instructions executed by ``cmd`` (valgrind's callgrind), or None without valgrind."""
    vg = shutil.which("valgrind")
    if vg is None:
        return None
    e = env()
    e["PYTHONHASHSEED"] = "0"
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=e)  # warm the caches
    res = subprocess.run([vg, "--tool=callgrind", "--callgrind-out-file=/dev/null", *cmd],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=e)
    counts = [int(line.split(":")[-1]) for line in res.stderr.splitlines() if "Collected :" in line]
    return counts[-1] if counts else None


def command_paths(fc_py: list[str]) -> list[list[str]]:
    code = ("import typer\nfrom fieldcal.cli import app\ncmd = typer.main.get_command(app)\n"
            "out = []\ndef walk(c, path):\n    for name, sub in sorted(getattr(c, 'commands', {}).items()):\n"
            "        out.append(path + [name]); walk(sub, path + [name])\nwalk(cmd, [])\n"
            "import json; print(json.dumps(out))")
    return json.loads(subprocess.run(fc_py + ["-c", code], capture_output=True, text=True, env=env(),
                                     check=True).stdout)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=11)
    ap.add_argument("--quick", action="store_true", help="time only a few --help pages")
    ap.add_argument("--instructions", action="store_true",
                    help="also count instructions of a few commands (valgrind; slow)")
    args = ap.parse_args()
    exe = shutil.which("fieldcal", path=os.path.dirname(sys.executable))
    fc = [exe] if exe else [sys.executable, "-m", "fieldcal"]
    heavy = subprocess.run(
        [sys.executable, "-c", "import sys; from fieldcal.cli import main; main(['run', '--help']);"
         f"print('\\n'.join(m for m in {HEAVY!r} if m in sys.modules))"],
        capture_output=True, text=True, env=env()).stdout.split("\n")
    paths = command_paths([sys.executable])
    if args.quick:
        paths = [p for p in paths if p[0] in ("run", "verify", "import", "campaign")]
    result: dict = {
        "benchmark": "cli_startup", "python": sys.version.split()[0],
        "caveat": "wall clock on a shared machine: compare with the references of the same run",
        "env": {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")},
        "reference_python_pass": measure([sys.executable, "-c", "pass"], args.repeat),
        "reference_import_typer": measure([sys.executable, "-c", "import typer"], args.repeat),
        "reference_import_fieldcal_cli": measure([sys.executable, "-c", "import fieldcal.cli"], args.repeat),
        "fieldcal_help": measure(fc + ["--help"], args.repeat),
        "fieldcal_version": measure(fc + ["--version"], args.repeat),
        "heavy_modules_loaded_by_run_help": [m for m in heavy if m in HEAVY],
        "help": {},
    }
    for p in paths:
        result["help"][" ".join(p)] = measure(fc + p + ["--help"], args.repeat)
    worst = max(result["help"].values(), key=lambda r: r["median_s"])
    result["help_worst"] = {"command": next(k for k, v in result["help"].items() if v is worst), **worst}
    with tempfile.TemporaryDirectory() as tmp:
        demo = os.path.join(tmp, "demo")
        # exit 1 when the simulated campaign fails a tolerance: its signed report is written all the same
        rc = subprocess.run(fc + ["demo", "--out", demo], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=env()).returncode
        if rc not in (0, 1):
            raise SystemExit(f"fieldcal demo exited {rc}")
        report = os.path.join(demo, "report.xlsx")
        result["verify"] = measure(fc + ["verify", report, "--keyring", os.path.join(demo, "keyring.yaml")],
                                   args.repeat)
        fresh = os.path.join(tmp, "fresh")

        def prepare():
            shutil.rmtree(fresh, ignore_errors=True)
            os.makedirs(fresh)
            shutil.copytree(os.path.join(demo, "exports"), os.path.join(fresh, "exports"))
            shutil.copy(os.path.join(demo, "campaign.yaml"), fresh)

        result["run_fresh_demo"] = measure(fc + ["run", fresh], args.repeat, prepare, ok=(0, 1))
        small = os.path.join(tmp, "small.csv")
        with open(small, "w", encoding="utf-8") as fh:
            fh.write("name,x,y,z\nP1,1,2,3\nP2,4,5,6\nP3,7,8,10\n")
        import_cmd = fc + ["import", small, "--units", "mm", "--csv", os.path.join(tmp, "out.csv")]
        result["import_3_rows_csv"] = measure(import_cmd, args.repeat)
        if args.instructions:
            counted = {"python_pass": [sys.executable, "-c", "pass"],
                       "import_typer": [sys.executable, "-c", "import typer"],
                       "fieldcal_help": fc + ["--help"], "fieldcal_version": fc + ["--version"],
                       "verify_help": fc + ["verify", "--help"],
                       "campaign_status_help": fc + ["campaign", "status", "--help"],
                       "verify": fc + ["verify", report, "--keyring", os.path.join(demo, "keyring.yaml")],
                       "import_3_rows_csv": import_cmd}
            result["instructions_millions"] = {
                k: None if n is None else round(n / 1e6, 1)
                for k, n in ((k, instructions(c)) for k, c in counted.items())}
    result["targets_s"] = {"help": 0.15, "verify": 0.15, "run_fresh_demo": 0.35}
    result["pass"] = {"help": result["help_worst"]["median_s"] <= 0.15,
                      "verify": result["verify"]["median_s"] <= 0.15,
                      "run_fresh_demo": result["run_fresh_demo"]["median_s"] <= 0.35}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
