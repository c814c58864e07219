"""Fuzz every input family fieldcal reads with mutated files; print counts as JSON.

    python bench/fuzz_inputs.py [--n 10000] [--seed 1] [--timeout 10]

Families: text exports (SA, FARO, CSV, Metrolog, spherical), xlsx workbooks, recipes,
campaign manifests, keyrings, key files, signature files, distance tables and campaign
stores (bit flips). Each input is fed to the public function the CLI calls, in this
process, and classified the way the CLI maps it to an exit code: a FieldcalError gives its
exit code (0 ok, 1 a failed check, 2 bad input); any other exception is a crash (exit 3),
an input running longer than --timeout seconds a timeout. Crashes and timeouts are the
failures (docs/records.md); the first few are listed with their exception.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import random
import resource
import shutil
import signal
import sys
import tempfile
import time
import traceback
import zipfile
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TOKENS = [b"\x00", b"-1e309", b"9" * 5000, b"nan", b"inf", b"&a", b"*a", b"? [a, b]", b"\xff\xfe",
          b"\"", b"'", b"\n" * 50, b",,,,", b";", b"\t", b"::", b"-", b"1e308", b"$rounds",
          b"<![CDATA[", b"</row>", b'<c r="A0">', b"<v>x</v>", b'{"', b"[]", b"{}", b"null", b"true"]
WEIGHTS = {"export": 2400, "xlsx": 1500, "recipe": 1000, "campaign": 1000, "keyring": 1000,
           "keyfile": 700, "signature": 300, "distances": 1000, "store": 1100}


class Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise Timeout()


def mutate(data: bytes, rng: random.Random) -> bytes:
    b = bytearray(data)
    for _ in range(rng.choice([1, 1, 2, 3, 5, 8])):
        if not b:
            b += rng.choice(TOKENS)
            continue
        i = rng.randrange(len(b))
        op = rng.random()
        if op < 0.25:
            b[i] ^= 1 << rng.randrange(8)
        elif op < 0.4:
            b[i] = rng.randrange(256)
        elif op < 0.55:
            del b[i:i + rng.randint(1, 64)]
        elif op < 0.7:
            j = rng.randrange(len(b))
            b[i:i] = b[j:j + rng.randint(1, 64)]
        elif op < 0.9:
            b[i:i] = rng.choice(TOKENS)
        else:
            del b[i:]
    return bytes(b)


def mutate_xlsx(raw: bytes, rng: random.Random) -> bytes:
    if rng.random() < 0.25:
        return mutate(raw, rng)  # the zip itself
    src = zipfile.ZipFile(io.BytesIO(raw))
    members = [i.filename for i in src.infolist()]
    target = rng.choice([m for m in members if m.startswith("xl/worksheets/")] * 3 + members)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename == target:
                data = mutate(data, rng)
            dst.writestr(info, data)
    return out.getvalue()


def _error_fixture(p: Path) -> bool:
    """A tests/data/io file kept for the error it gives (its .expected.json has 'error')."""
    exp = p.with_name(p.stem + ".expected.json")
    try:
        return "error" in json.loads(exp.read_text())
    except (OSError, ValueError):
        return False


class Seeds:
    """Valid inputs of every family, made once in a temporary folder."""

    def __init__(self, tmp: Path) -> None:
        from fieldcal.report import keys
        from fieldcal.report.writer import write_report
        from fieldcal.resources import shipped
        from fieldcal.sim.site import load_site, simulate

        self.tmp = tmp
        camp = simulate(load_site(shipped("templates", "site-seed-hall.yaml")), tmp / "camp")
        self.camp = camp
        exports = sorted(p for p in (camp / "exports").rglob("*") if p.is_file())
        data_io = sorted(p for p in (ROOT / "tests" / "data" / "io").glob("*")
                         if p.is_file() and not p.name.endswith(".json") and not _error_fixture(p))
        self.exports = [p for p in exports + data_io if p.suffix.lower() != ".xlsx"]
        self.xlsx = [p for p in exports + data_io if p.suffix.lower() == ".xlsx"]
        self.distances = [p for p in self.exports if "dist" in p.name.lower()]
        if not self.distances:  # a self-calibration table: 5 stations, all 10 distances
            import itertools
            import math

            pos = {"M1": (0, 0, 0), "M2": (4000, 0, 0), "M3": (1500, 3500, 0),
                   "M4": (1800, 1200, 2500), "M5": (3000, 2800, 1200)}
            rows = ["from,to,distance,sigma"] + [
                f"{a},{b},{math.dist(pos[a], pos[b]):.4f},0.010"
                for a, b in itertools.combinations(sorted(pos), 2)]
            p = tmp / "distances.csv"
            p.write_text("\n".join(rows) + "\n")
            self.distances = [p]
        self.recipes = sorted(Path(shipped("procedures", "external-field.yaml")).parent.glob("*.yaml"))
        self.manifest = (camp / "campaign.yaml").read_bytes()
        kd = tmp / "keys"
        keys.new_key("fz", "Fuzz Signer", "pw", ("prepared",), kd)
        self.key_dir = kd
        self.keyfile = (kd / "fz.key.json").read_bytes()
        self.keyring = keys.export_keyring(keys.list_keys(kd)).encode()
        from fieldcal.app.campaigns import run

        run(camp)
        signer = keys.load_signer("fz", "pw", kd)
        res = write_report(camp, camp / "reports" / "fuzz.xlsx", signer=signer, meaning="prepared")
        self.report = res.path
        self.sig = res.sig_path.read_bytes()
        (tmp / "ring.yaml").write_bytes(self.keyring)
        self.db = (camp / "fieldcal.db")
        import sqlite3

        c = sqlite3.connect(self.db)
        c.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        c.close()
        self.db_bytes = self.db.read_bytes()


def make_case(family: str, seeds: Seeds, rng: random.Random, work: Path, mutated: bool = True):
    """(callable, description) of one mutated input (``mutated=False``: the seed itself)."""
    from fieldcal.io import ImportOptions, read_export

    mutate = globals()["mutate"] if mutated else (lambda data, rng: data)
    mutate_xlsx = globals()["mutate_xlsx"] if mutated else (lambda data, rng: data)

    if family == "export":
        src = rng.choice(seeds.exports)
        p = work / f"in{src.suffix}"
        p.write_bytes(mutate(src.read_bytes(), rng))
        opts = ImportOptions(units=rng.choice([None, "mm", "m"]))
        return (lambda: read_export(str(p), opts)), src.name
    if family == "xlsx":
        src = rng.choice(seeds.xlsx)
        p = work / "in.xlsx"
        p.write_bytes(mutate_xlsx(src.read_bytes(), rng))
        return (lambda: read_export(str(p), ImportOptions(format="xlsx", units="mm"))), src.name
    if family == "distances":
        from fieldcal.io.distances import read_distances

        src = rng.choice(seeds.distances)
        p = work / "dist.csv"
        p.write_bytes(mutate(src.read_bytes(), rng))
        return (lambda: read_distances(str(p))), src.name
    if family == "recipe":
        from fieldcal.procedure.load import load_recipe

        src = rng.choice(seeds.recipes)
        p = work / "recipe.yaml"
        p.write_bytes(mutate(src.read_bytes(), rng))
        return (lambda: load_recipe(p)), src.name
    if family == "campaign":
        from fieldcal.campaign.manifest import load_campaign
        from fieldcal.procedure.run import plan

        folder = work / "c"
        folder.mkdir(exist_ok=True)
        (folder / "campaign.yaml").write_bytes(mutate(seeds.manifest, rng))
        return (lambda: plan(load_campaign(folder))), "campaign.yaml"
    if family == "keyring":
        from fieldcal.report.keyring import load_keyring

        p = work / "ring.yaml"
        p.write_bytes(mutate(seeds.keyring, rng))
        return (lambda: load_keyring(p)), "keyring.yaml"
    if family == "keyfile":
        from fieldcal.report import keys

        kd = work / "kd"
        kd.mkdir(exist_ok=True)
        p = kd / "fz.key.json"
        p.write_bytes(mutate(seeds.keyfile, rng))
        os.chmod(p, 0o600)
        return (lambda: keys.load_signer("fz", "pw", kd)), "fz.key.json"
    if family == "signature":
        from fieldcal.report.keyring import load_keyring
        from fieldcal.report.signing import sig_path_for
        from fieldcal.report.verify import verify_report

        rep = work / "r.xlsx"
        if not rep.exists():
            shutil.copyfile(seeds.report, rep)
        sig_path_for(rep).write_bytes(mutate(seeds.sig, rng))
        ring = load_keyring(seeds.tmp / "ring.yaml")

        def go():
            v = verify_report(rep, ring)
            if not v.valid:
                raise _Exit1()
        return go, "report.xlsx.sig.json"
    if family == "store":
        from fieldcal.store import Store

        p = work / "fieldcal.db"
        for q in (p, Path(f"{p}-wal"), Path(f"{p}-shm")):
            if q.exists():
                q.unlink()
        b = bytearray(seeds.db_bytes)
        for _ in range(rng.choice([1, 1, 2, 4, 8]) if mutated else 0):
            i = rng.randrange(100, len(b))  # keep the header's magic: a flip inside the pages
            b[i] ^= 1 << rng.randrange(8)
        p.write_bytes(bytes(b))

        def go():
            with Store.open(p, readonly=True) as st:
                problems = st.verify()
                st.meta_get("campaign")
            if problems:
                raise _Exit1()
        return go, "fieldcal.db"
    raise ValueError(family)


class _Exit1(Exception):
    """A reported failed check (exit 1), e.g. a signature that does not verify."""


def classify(fn, timeout: float) -> tuple[str, str | None]:
    from fieldcal.errors import FieldcalError

    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        fn()
        return "0", None
    except _Exit1:
        return "1", None
    except FieldcalError as exc:
        return str(exc.exit_code), (None if exc.exit_code != 2 else "msg:" + str(exc))
    except Timeout:
        return "timeout", "timeout"
    except BaseException as exc:  # noqa: BLE001 - this is what the harness counts
        if isinstance(exc, KeyboardInterrupt):
            raise
        tb = traceback.extract_tb(exc.__traceback__)
        last = next((f for f in reversed(tb) if "fieldcal" in f.filename), tb[-1] if tb else None)
        where = f"{Path(last.filename).name}:{last.lineno}" if last else "?"
        return "3", f"{type(exc).__name__} at {where}: {str(exc)[:100]}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=10.0)
    ap.add_argument("--memory-mb", type=int, default=3072, help="address-space limit (MiB)")
    args = ap.parse_args()
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = args.memory_mb * 1024 * 1024
    resource.setrlimit(resource.RLIMIT_AS, (limit if hard == resource.RLIM_INFINITY else min(limit, hard), hard))
    signal.signal(signal.SIGALRM, _alarm)
    rng = random.Random(args.seed)
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="fieldcal-fuzz-"))
    try:
        seeds = Seeds(tmp)
        total = sum(WEIGHTS.values())
        plan = [f for f, w in WEIGHTS.items() for _ in range(round(args.n * w / total))]
        rng.shuffle(plan)
        seeds_ok = {}
        for family in WEIGHTS:  # the unmutated seeds must pass: else the counts mean little
            work = tmp / "work" / family
            work.mkdir(parents=True, exist_ok=True)
            fn, _ = make_case(family, seeds, random.Random(0), work, mutated=False)
            code, why = classify(fn, args.timeout)
            seeds_ok[family] = (code, None if why is None else why[:200])
        per: dict[str, Counter] = {f: Counter() for f in WEIGHTS}
        examples: dict[str, list] = {}
        unnamed: Counter = Counter()
        unnamed_examples: list = []
        for k, family in enumerate(plan):
            work = tmp / "work" / family
            work.mkdir(parents=True, exist_ok=True)
            fn, src = make_case(family, seeds, rng, work)
            code, why = classify(fn, args.timeout)
            per[family][code] += 1
            if why is not None and why.startswith("msg:"):  # exit 2: does it name the file?
                if str(work) not in why:
                    unnamed[family] += 1
                    if len(unnamed_examples) < 10:
                        unnamed_examples.append({"family": family, "message": why[4:200]})
                why = None
            if why is not None and len(examples.setdefault(why, [])) < 1:
                examples[why].append({"family": family, "seed_file": src, "case": k})
        codes = Counter()
        for c in per.values():
            codes.update(c)
        out = {
            "inputs": len(plan), "seed": args.seed, "timeout_s": args.timeout,
            "exit_codes": dict(sorted(codes.items())),
            "crashes": codes.get("3", 0), "timeouts": codes.get("timeout", 0),
            "seed_exit_codes": {f: c for f, (c, _) in seeds_ok.items()},
            "seed_messages": {f: w for f, (_, w) in seeds_ok.items() if w},
            "families": {f: {"n": sum(c.values()), "exit_codes": dict(sorted(c.items())),
                             "crashes": c.get("3", 0), "timeouts": c.get("timeout", 0)}
                         for f, c in per.items()},
            "exit2_not_naming_the_file": dict(unnamed), "exit2_unnamed_examples": unnamed_examples,
            "distinct_failures": [{"failure": w, **e[0]} for w, e in list(examples.items())[:25]],
            "seconds": round(time.perf_counter() - t0, 1),
        }
        print(json.dumps(out, indent=1))
        return 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
