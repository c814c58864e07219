"""Benchmark: writing the report of the demo campaign and of a 10,000-observation campaign.

Prints one JSON object. Targets (issue 5): demo report <= 0.5 s, 10,000 observations <= 5 s.
``report_s`` is the in-process time of gather + render + atomic save (what the target
covers); ``cli_s`` the whole ``fieldcal report`` process (Python start-up and imports
included); ``sign_s``/``verify_s`` the signing and verification passes (content digest).

    python bench/bench_report.py [--repeat 3]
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
    args = ap.parse_args()
    from fieldcal.demo import run_demo
    from fieldcal.report import keys, render_to, write_report
    from fieldcal.report.digest import content_digest
    from fieldcal.report.keyring import load_keyring
    from fieldcal.report.verify import verify_report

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
            rep = best(lambda: render_to(folder, xlsx), args.repeat)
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
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out["python"] = sys.version.split()[0]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
