"""Benchmark: writing the report of the demo campaign, of a 10,000-observation campaign and
(whole ``fieldcal report`` process) of a 210,000-observation campaign.

Prints one JSON object. Targets: demo report <= 0.5 s, 10,000 observations <= 5 s;
210,000 observations <= 60 s and <= 1 GB peak memory (``big.rss_mb``, the process's maximum
resident set). ``loadavg`` is printed too: on a loaded machine the times are inflated.
``report_s`` is the in-process time of gather + render + atomic save (what the target
covers); ``cli_s`` the whole ``fieldcal report`` process (Python start-up and imports
included); ``sign_s``/``verify_s`` the signing and verification passes (content digest).

    python bench/bench_report.py [--repeat 3] [--big 210000]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def grow(folder: Path, n_total: int) -> int:
    """Add one synthetic import so the store holds ``n_total`` observations."""
    from fieldcal.store import Store

    with Store.open(folder / "fieldcal.db") as st:
        have = len(st.observations())
        n = max(0, n_total - have)
        lines = [f"PT{i:05d} {1000 + i * 0.001:.6f} {2000 - i * 0.002:.6f} {3000.5:.6f}"
                 for i in range(n)]
        raw = ("\n".join(lines) + "\n").encode()
        sha = st.add_raw_file("bench-extra.txt", raw)
        obs = [{"point": f"PT{i:05d}", "round": 1 + i % 3, "x": 1000 + i * 0.001,
                "y": 2000 - i * 0.002, "z": 3000.5, "line": i + 1, "column": 1,
                "text": lines[i]} for i in range(n)]
        st.add_import("bench-extra", "X", None, sha, "delimited", "mm", obs)
        return len(st.observations())


_MEASURE = """
import json, resource, subprocess, sys, time
t = time.perf_counter()
rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
wall = time.perf_counter() - t
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"rc": rc.returncode, "err": rc.stderr.decode()[-400:], "wall_s": wall,
                  "cpu_s": ru.ru_utime + ru.ru_stime, "rss_mb": ru.ru_maxrss / 1024}))
"""


def whole_report(exe: Path, folder: Path, xlsx: Path) -> dict:
    """``fieldcal report`` as a process: wall time, CPU time and peak resident memory. It is
    started from a small fresh interpreter: a child forked from this (big) process would
    count this one's pages in its peak."""
    got = json.loads(subprocess.run(
        [sys.executable, "-c", _MEASURE, str(exe), "report", str(folder), "-o", str(xlsx)],
        capture_output=True, text=True, check=True, env=dict(os.environ, NO_COLOR="1")).stdout)
    if got["rc"] != 0:
        raise SystemExit(f"fieldcal report failed: {got['err']}")
    return {"wall_s": round(got["wall_s"], 2), "cpu_s": round(got["cpu_s"], 2),
            "rss_mb": round(got["rss_mb"], 1), "xlsx_bytes": xlsx.stat().st_size}


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--big", type=int, default=210_000, help="observations of the big case (0: skip)")
    args = ap.parse_args()
    from fieldcal.app.demo import run_demo
    from fieldcal.report import keys
    from fieldcal.report.contents import content_digest
    from fieldcal.report.keyring import load_keyring
    from fieldcal.report.verify import verify_report
    from fieldcal.report.writer import render_to, write_report

    tmp = Path(tempfile.mkdtemp(prefix="fieldcal-bench-report-"))
    out: dict = {"bench": "report", "repeat": args.repeat}
    try:
        demo = tmp / "demo"
        run_demo(demo)
        big = tmp / "big"
        shutil.copytree(demo, big)
        n_big = grow(big, 10_000)
        info = keys.new_key("bench", "Bench Signer", "pw", key_dir=tmp / "keys")
        signer = keys.load_signer("bench", "pw", key_dir=tmp / "keys")
        (tmp / "ring.yaml").write_text(keys.export_keyring([info]))
        ring = load_keyring(tmp / "ring.yaml")
        exe = Path(sys.executable).with_name("fieldcal")
        for name, folder, target in (("demo", demo, 0.5), ("obs_10000", big, 5.0)):
            xlsx = tmp / f"{name}.xlsx"
            render_to(folder, xlsx)  # warm imports
            rep = best(lambda folder=folder, xlsx=xlsx: render_to(folder, xlsx), args.repeat)
            t = time.perf_counter()
            subprocess.run([str(exe), "report", str(folder), "-o", str(tmp / f"{name}-cli.xlsx")],
                           check=True, capture_output=True, env=dict(os.environ, NO_COLOR="1"))
            cli = time.perf_counter() - t
            t = time.perf_counter()
            res = write_report(folder, tmp / f"{name}-signed.xlsx", signer=signer, meaning="prepared")
            sign = time.perf_counter() - t
            t = time.perf_counter()
            v = verify_report(res.path, ring)
            ver = time.perf_counter() - t
            t = time.perf_counter()
            content_digest(res.path)  # what verify adds when the bytes differ
            dig = time.perf_counter() - t
            out[name] = {"observations": n_big if name != "demo" else None,
                         "report_s": round(rep, 4), "target_s": target, "ok": rep <= target,
                         "cli_s": round(cli, 4), "report_and_sign_s": round(sign, 4),
                         "verify_s": round(ver, 4), "content_digest_s": round(dig, 4),
                         "valid": v.valid,
                         "xlsx_bytes": res.path.stat().st_size}
        from fieldcal.store import Store

        with Store.open(demo / "fieldcal.db") as st:
            out["demo"]["observations"] = len(st.observations())
        if args.big:
            huge = tmp / "huge"
            shutil.copytree(demo, huge)
            n = grow(huge, args.big)
            out["big"] = dict(observations=n, **whole_report(exe, huge, tmp / "huge.xlsx"),
                              target_s=60.0, target_rss_mb=1024)
            out["big"]["ok"] = out["big"]["wall_s"] <= 60.0 and out["big"]["rss_mb"] <= 1024
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out["python"] = sys.version.split()[0]
    out["loadavg"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
