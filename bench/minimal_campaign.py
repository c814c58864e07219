"""The baseline of bench_batch.py: a minimal hand-written script doing a demo campaign's
essential work, with no fieldcal code (numpy, scipy.special, PyYAML, openpyxl and
cryptography only).

Per campaign folder, the same checks and verdicts as `fieldcal run` of the demo recipes
(docs/methods.md, docs/uncertainty.md):
- parse the exports (SA text, FARO CAM2, CSV, xlsx, Metrolog), keeping each value's line;
- the external field (level + TB1/TB2 frame per round, mean of rounds), the three inner
  fields (multipoint best fit, two points + level, two stations with a transfer), the
  consistency stations located per round and compared inside with outside;
- first-order uncertainty: every shot a source (its Hz, V, D errors from the instrument model
  in campaign.yaml), every level a source (two tilts); the frame and the best fits linearised
  by central differences of the same function, the targets of a fit entering linearly; a
  published field keeps its sensitivities (as fieldcal stores them: sources with a non-zero
  effect, by name), so later fields and differences keep their correlations;
- the risk of every tolerance: the statistic sampled from the first-order Gaussian (20,000
  draws, seeded from the step exactly as fieldcal seeds it, the sources in the order the
  chain meets them, so the same draws and the same numbers), `auto` round limits as the 99 %
  quantile, the recipe's default beside it, the campaign's 1 - prod(1 - p);
- acceptances: round repeatability (three states, 0.8 warns), fit RMS and max per round,
  containment of the targets (Abbe, a warning), conditioning of the fit (a warning), the
  consistency mean and all-measurement tolerances, En per check point and axis, the inner
  methods' agreement (per point En and the joint chi-square at 99 %);
- one xlsx with openpyxl with the report's sheets (Summary with steps, decision rules and
  risks; one sheet per field with sigma and U (k = 2); Consistency with tables 5-8, method
  agreement and two charts; Fits with residuals and containment; Imports with SHA-256;
  Observations with their source lines; Audit (a hash chain of this script's records);
  Signature), and an Ed25519 signature of its bytes (one key per process).
It knows only the demo recipes' defaults and the demo's geometry (4 fit points, 3-D hulls).

    python bench/minimal_campaign.py DIR...     # prints one JSON object per run

Its numbers are compared with fieldcal's store by bench_batch.py.
"""

from __future__ import annotations

import hashlib
import io
import json
import sys
from datetime import UTC, datetime
from itertools import combinations
from pathlib import Path

import numpy as np
import yaml

ARCSEC = np.pi / 648000.0
WARN = 0.8
N_SAMPLES = 20000
FALSE_FAIL = 0.01
DEFAULTS = {"outer_ers": ["ERS1", "ERS2", "ERS3", "ERS4"], "inner_ers": ["ERS5", "ERS6", "ERS7", "ERS8"],
            "check_points": ["P1", "P2", "P3", "P4"], "direction_points": ["TB1", "TB2"],
            "origin": [3000.0, 0.0, 5000.0], "fit_rms_tol_mm": 0.05, "fit_max_tol_mm": 0.10,
            "mean_tol_mm": 0.10, "all_tol_mm": 0.15, "methods": ["multipoint", "two-point-level", "two-station"]}
ROUND_DEFAULT = {"external-field": 0.05}  # the recipes' round_tol_mm; the others 0.10 mm
ORDER = {"pass": 0, "warn": 1, "fail": 2}


def worst(*outcomes):
    return max(outcomes, key=ORDER.get) if outcomes else "pass"


def judge(value, limit):
    return "fail" if value > limit else "warn" if value > WARN * limit else "pass"


# ------------------------------------------------------------------ exports -> rounds


def _by_repetition(rows):
    rounds: list[dict] = []
    for row in rows:
        for r in rounds:
            if row[0] not in r:
                r[row[0]] = row
                break
        else:
            rounds.append({row[0]: row})
    return rounds


def read_export(path: Path) -> list[dict]:
    """Rounds of {point: (name, xyz mm, line, column, text)} from one export file."""
    if path.suffix == ".xlsx":
        from openpyxl import load_workbook

        wb = load_workbook(path, read_only=True, data_only=True)
        out = []
        for ws in wb.worksheets:
            pts = {}
            for i, row in enumerate(ws.iter_rows(min_row=4, values_only=True), start=4):
                if row and row[0] is not None:
                    pts[str(row[0])] = (str(row[0]), np.array(row[1:4], dtype=float), i, 2,
                                        " | ".join(f"{v}" for v in row[1:4]))
            out.append(pts)
        wb.close()
        return out
    text = path.read_text(encoding="utf-8")
    rows = []
    lines = text.splitlines()
    if path.suffix == ".xyz":  # Metrolog name;x;y;z (decimal comma possible)
        for i, line in enumerate(lines, start=1):
            if line.strip():
                c = line.split(";")
                rows.append((c[0], np.array([float(v.replace(",", ".")) for v in c[1:4]]), i, 2, line))
    elif path.suffix == ".csv":  # name,x,y,z with a header
        for i, line in enumerate(lines[1:], start=2):
            if line.strip():
                c = line.split(",")
                rows.append((c[0], np.array([float(v) for v in c[1:4]]), i, 2, line))
    elif text.startswith("//"):  # SpatialAnalyzer: collection, group, point, x, y, z
        for i, line in enumerate(lines, start=1):
            if line.strip() and not line.startswith("//"):
                c = [v.strip() for v in line.split(",")]
                rows.append((c[2], np.array([float(v) for v in c[3:6]]), i, 4, line))
    else:  # FARO CAM2: TAB separated, header, thousands separators
        head_i = next(i for i, ln in enumerate(lines) if ln.strip())
        head = [h.strip() for h in lines[head_i].split("\t")]
        i_id, i_x = head.index("Feature"), head.index("x")
        for i, line in enumerate(lines[head_i + 1:], start=head_i + 2):
            if line.strip():
                c = [v.strip() for v in line.split("\t")]
                rows.append((c[i_id], np.array([float(v.replace(",", "")) for v in c[i_x:i_x + 3]]), i, i_x + 1,
                             line))
    return _by_repetition(rows)


# ------------------------------------------------------------------ first order: value + sensitivities


class Lin:
    """value + sum_s sens[s] @ z_s, z_s standard normal; sources keep the order they are met."""

    __slots__ = ("v", "s")

    def __init__(self, v, s=None):
        self.v = np.asarray(v, dtype=float).reshape(-1)
        self.s = s or {}

    def cov(self):
        c = np.zeros((len(self.v), len(self.v)))
        for m in self.s.values():
            c += m @ m.T
        return c

    def sigma(self):
        return np.sqrt(np.clip(np.diag(self.cov()), 0, None))

    def part(self, rows):
        return Lin(self.v[rows], {k: m[rows] for k, m in self.s.items()})


def stack(parts):
    s = {}
    widths = {}
    for p in parts:
        for k, m in p.s.items():
            widths.setdefault(k, m.shape[1])
    for k, w in widths.items():
        s[k] = np.vstack([p.s[k] if k in p.s else np.zeros((len(p.v), w)) for p in parts])
    return Lin(np.concatenate([p.v for p in parts]), s)


def minus(a, b):
    s = {}
    for k in list(a.s) + [k for k in b.s if k not in a.s]:
        w = (a.s[k] if k in a.s else b.s[k]).shape[1]
        s[k] = a.s.get(k, np.zeros((len(a.v), w))) - b.s.get(k, np.zeros((len(b.v), w)))
    return Lin(a.v - b.v, s)


def mean(parts):
    q, n, k = stack(parts), len(parts), len(parts[0].v)
    return Lin(q.v.reshape(n, k).mean(axis=0), {key: m.reshape(n, k, -1).mean(axis=0) for key, m in q.s.items()})


def split(q):
    return [q.part(slice(i, i + 3)) for i in range(0, len(q.v), 3)]


def through(J, inp, value):
    return Lin(value, {k: J @ m for k, m in inp.s.items()})


def fd_jacobian(fn, x):
    """Central differences, step 1e-7 relative (1e-7 absolute near zero)."""
    y0 = fn(x)
    J = np.empty((len(y0), len(x)))
    for j in range(len(x)):
        h = max(1e-7, 1e-7 * abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (fn(xp) - fn(xm)) / (2 * h)
    return J


class Model:
    """The tracker's reading uncertainty (k = 1) from campaign.yaml's instrument."""

    def __init__(self, d):
        self.hz, self.vv = d.get("sigma_hz_arcsec", 0) * ARCSEC, d.get("sigma_v_arcsec", 0) * ARCSEC
        self.t, self.d, self.ppm = d.get("sigma_transverse_mm", 0), d.get("sigma_d_mm", 0), d.get("sigma_d_ppm", 0)
        self.level = d.get("sigma_level_arcsec", 0) * ARCSEC

    def shot(self, p, source):
        d = float(np.linalg.norm(p))
        hz, v = np.arctan2(p[1], p[0]), np.arccos(np.clip(p[2] / d, -1, 1))
        sv, cv, sh, chz = np.sin(v), np.cos(v), np.sin(hz), np.cos(hz)
        J = np.array([[-d * sv * sh, d * cv * chz, sv * chz], [d * sv * chz, d * cv * sh, sv * sh],
                      [0.0, -d * sv, cv]])
        s = [np.hypot(self.hz, self.t / (d * abs(sv))), np.hypot(self.vv, self.t / d),
             np.hypot(self.d, self.ppm * 1e-6 * d)]
        return Lin(p, {source: J * np.array(s)[None, :]})

    def up(self, u, source):
        u = np.asarray(u, dtype=float) / np.linalg.norm(u)
        e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        return Lin(u, {source: self.level * np.column_stack([e1, np.cross(u, e1)])})


# ------------------------------------------------------------------ geometry


def level_frame(up, tb1, tb2, origin):
    """R, t of T_assembly_from_station: z = up, x = horizontal TB1 -> TB2, M = origin."""
    up = up / np.linalg.norm(up)
    d = tb2 - tb1
    h = d - np.dot(d, up) * up
    x = h / np.linalg.norm(h)
    R = np.vstack([x, np.cross(up, x), up])
    return R, np.asarray(origin) - R @ ((tb1 + tb2) / 2)


def kabsch(a, b):
    ac, bc = a.mean(axis=0), b.mean(axis=0)
    U, _, Vt = np.linalg.svd((a - ac).T @ (b - bc))
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, bc - R @ ac


def rotvec(R):
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = float(np.linalg.norm(v))
    a = float(np.arctan2(s, 0.5 * (np.trace(R) - 1.0)))
    return v * (a / s) if s > 1e-300 else v


def skew(q):
    return np.array([[0.0, -q[2], q[1]], [q[2], 0.0, -q[0]], [-q[1], q[0], 0.0]])


def framed(up, tb1, tb2, pts, origin):
    """Points in the level frame of one round, to first order (the frame differenced)."""
    inp = stack([up, tb1, tb2, *pts])
    x, n = inp.v, len(pts)
    R, t = level_frame(x[0:3], x[3:6], x[6:9], origin)
    P = x[9:].reshape(n, 3)

    def fn(z):
        R_, t_ = level_frame(z[0:3], z[3:6], z[6:9], origin)
        return (P @ R_.T + t_).reshape(-1)

    J = np.zeros((3 * n, len(x)))
    J[:, :9] = fd_jacobian(fn, x[:9].copy())
    for i in range(n):
        J[3 * i:3 * i + 3, 9 + 3 * i:12 + 3 * i] = R
    return split(through(J, inp, (P @ R.T + t).reshape(-1)))


class Fit:
    """A rigid best fit of measured onto nominal (Lins), linearised once: the pose's Jacobian
    by central differences, the targets and residuals from it (docs/uncertainty.md)."""

    def __init__(self, measured, nominal):
        self.n = len(measured)
        self.inp = stack([*measured, *nominal])
        x = self.inp.v
        a, b = x[:3 * self.n].reshape(-1, 3), x[3 * self.n:].reshape(-1, 3)
        self.R, self.t = kabsch(a, b)
        self.a, self.b = a, b
        R0 = self.R

        def pose(z):
            R, t = kabsch(z[:3 * self.n].reshape(-1, 3), z[3 * self.n:].reshape(-1, 3))
            return np.concatenate([t, rotvec(R @ R0.T)])

        self.Jp = fd_jacobian(pose, x.copy())
        self.e = a @ self.R.T + self.t - b
        self.norms = np.linalg.norm(self.e, axis=1)
        self.rms, self.max = float(np.sqrt(np.mean(self.norms ** 2))), float(self.norms.max())

    def targets(self, tg):
        """The targets (Lins in the station frame) carried into the nominal frame."""
        inp = stack([self.inp, *tg])
        m, k = len(tg), 6 * self.n
        T = inp.v[k:].reshape(m, 3)
        J = np.zeros((3 * m, len(inp.v)))
        for i in range(m):
            J[3 * i:3 * i + 3, :k] = self.Jp[0:3] - skew(self.R @ T[i]) @ self.Jp[3:6]
            J[3 * i:3 * i + 3, k + 3 * i:k + 3 * i + 3] = self.R
        return split(through(J, inp, (T @ self.R.T + self.t).reshape(-1)))

    def residuals(self):
        """e = R a + t - b of every fit point, to first order."""
        n = self.n
        J = np.zeros((3 * n, 6 * n))
        for i in range(n):
            J[3 * i:3 * i + 3] = self.Jp[0:3] - skew(self.R @ self.a[i]) @ self.Jp[3:6]
            J[3 * i:3 * i + 3, 3 * i:3 * i + 3] += self.R
            J[3 * i:3 * i + 3, 3 * n + 3 * i:3 * n + 3 * i + 3] -= np.eye(3)
        return through(J, self.inp, self.e.reshape(-1))

    def predicted_mm(self, targets_xyz):
        """Conditioning (docs/operator.md): the largest predicted error of the targets, and
        the condition number, for point errors of max(0.01, residual sigma) mm."""
        a = self.b
        c = a.mean(axis=0)
        pa, pq = a - c, np.asarray(targets_xyz) - c
        L = float(np.sqrt(np.mean(np.sum(pa ** 2, axis=1)))) or 1.0
        sigma = max(0.01, float(np.sqrt(np.sum(self.e ** 2) / (3 * self.n - 6))))

        def jac(p):
            cols = [np.tile(e, (len(p), 1)) for e in np.eye(3)]
            cols += [np.cross(np.eye(3)[i], p) / L for i in range(3)]
            return np.stack([c_.reshape(-1) for c_ in cols], axis=1)

        N = jac(pa).T @ jac(pa)
        ev = np.linalg.eigvalsh(N)
        C = sigma ** 2 * np.linalg.inv(N)
        Jq = jac(pq).reshape(len(pq), 3, 6)
        return float(np.sqrt(np.einsum("nij,jk,nik->n", Jq, C, Jq)).max()), float(np.sqrt(ev[-1] / ev[0]))


def containment(hull, targets):
    """Distance (mm) of each target outside the tetrahedron of the 4 fit points, 0 inside
    (1 nm tolerance): the nearest face it sees (docs/methods.md §3)."""
    out = []
    faces = []
    for f in combinations(range(4), 3):
        A, B, C = hull[list(f)]
        nrm = np.cross(B - A, C - A)
        nrm /= np.linalg.norm(nrm)
        other = hull[[i for i in range(4) if i not in f][0]]
        if np.dot(other - A, nrm) > 0:
            nrm = -nrm
        faces.append((A, B, C, nrm))
    for p in targets:
        s = [float(np.dot(p - A, nrm)) for A, B, C, nrm in faces]
        if max(s) <= 1e-6:
            out.append(0.0)
            continue
        out.append(min(_tri_dist(p, A, B, C, nrm, si) for (A, B, C, nrm), si in zip(faces, s) if si > 0))
    return out


def _tri_dist(p, A, B, C, nrm, s):
    q = p - s * nrm
    v0, v1, v2 = B - A, C - A, q - A
    d00, d01, d11, d20, d21 = v0 @ v0, v0 @ v1, v1 @ v1, v2 @ v0, v2 @ v1
    den = d00 * d11 - d01 * d01
    v, w = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
    if v >= 0 and w >= 0 and v + w <= 1:
        return abs(s)
    best = np.inf
    for P0, P1 in ((A, B), (B, C), (C, A)):
        e = P1 - P0
        t = np.clip(np.dot(p - P0, e) / np.dot(e, e), 0, 1)
        best = min(best, float(np.linalg.norm(p - P0 - t * e)))
    return best


# ------------------------------------------------------------------ risk


def draws(key, q):
    """20,000 draws of q's zero-mean errors, seeded from the step as fieldcal seeds it."""
    h = hashlib.sha256("\0".join(map(str, key)).encode()).digest()
    rng = np.random.default_rng(int.from_bytes(h[:8], "little"))
    S = np.hstack([m for m in q.s.values() if m.size])
    return rng.standard_normal((N_SAMPLES, S.shape[1])) @ S.T


def fit_risk(key, residual_rounds, rms_tol, max_tol):
    y = draws(key, stack(residual_rounds))
    e = np.linalg.norm(y.reshape(len(y), len(residual_rounds), -1, 3), axis=3)
    rms, mx = np.sqrt((e ** 2).mean(axis=2)).max(axis=1), e.max(axis=(1, 2))
    return float(np.mean((rms > rms_tol) | (mx > max_tol)))


def stored(points):
    """A published field as later chains see it: each point's non-zero sources, by name."""
    return {n: Lin(q.v, {k: q.s[k] for k in sorted(q.s) if np.any(q.s[k])}) for n, q in points.items()}


# ------------------------------------------------------------------ the campaign


class Campaign:
    def __init__(self, folder: Path):
        self.folder = folder
        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
        self.man = yaml.load((folder / "campaign.yaml").read_text(encoding="utf-8"), Loader=loader)
        self.procs = {p["run"]: p for p in self.man["procedures"]}
        self.model = Model(self.man["instrument"])
        self.steps, self.risks, self.fits, self.outside = [], {}, [], []
        self.observations, self.imports, self.fields, self.sigma, self.rounds_dev = [], [], {}, {}, {}
        self.limits, self.consistency, self.agreement = {}, {}, {}
        self.audit = []

    def P(self, run):
        return {**DEFAULTS, **(self.procs[run].get("parameters") or {})}

    def step(self, proc, sid, kind, outcome, msg):
        self.steps.append((proc, sid, kind, outcome, msg))
        self.log("step_run", {"procedure": proc, "step_id": sid, "outcome": outcome, "message": msg})

    def log(self, action, detail):
        prev = self.audit[-1][4] if self.audit else "0" * 64
        body = json.dumps(detail, sort_keys=True, separators=(",", ":"))
        h = hashlib.sha256(f"{prev}|{action}|{body}".encode()).hexdigest()
        self.audit.append((len(self.audit) + 1, datetime.now(UTC).isoformat(), action, body, h, prev))

    def measure(self, run, st, sid):
        entry = self.procs[run]["stations"][st]
        rounds = []
        for rel in entry["exports"]:
            raw = (self.folder / rel).read_bytes()
            sha = hashlib.sha256(raw).hexdigest()
            self.imports.append((len(self.imports) + 1, run, st, Path(rel).suffix.lstrip("."), Path(rel).name, sha))
            self.log("import", {"procedure": run, "station": st, "file": Path(rel).name, "sha256": sha})
            got = read_export(self.folder / rel)
            for r in got:
                k = len(rounds) + 1
                for n, (_, v, line, col, text) in r.items():
                    self.observations.append((run, st, len(self.imports), k, n, *v.tolist(), line, col, text))
                rounds.append({n: row[1] for n, row in r.items()})
        self.step(run, sid, "measure", "pass", f"{len(rounds[0])} points x {len(rounds)} rounds from station {st}")
        return [{n: self.model.shot(v, f"{run}/{st}/{sid}/r{k}/{n}") for n, v in sorted(r.items())}
                for k, r in enumerate(rounds, start=1)]

    def level(self, run, st, sid):
        entry = self.procs[run]["stations"][st]
        up = [0.0, 0.0, 1.0] if entry.get("levelled") else entry["level"]["up"]
        up = np.asarray(up, dtype=float) / np.linalg.norm(up)
        tilt = np.degrees(np.arccos(np.clip(up[2], -1, 1))) * 3600
        self.step(run, sid, "level", "pass", f"level of {st}: tilt {tilt:.1f} arcsec")
        return self.model.up(up, f"{run}/{st}/level")

    def average(self, run, sid, per_round, names, key_tol, default):
        """Mean of rounds, its round tolerance (auto: the 99 % quantile of the sampled max
        |deviation|) and the published points' first order."""
        m = mean(per_round)
        y = draws((run, sid, "round_tol"), stack([minus(q, m) for q in per_round]))
        stat = np.abs(y).max(axis=1)
        auto = key_tol == "auto"
        tol = float(np.quantile(stat, 1.0 - FALSE_FAIL)) if auto else float(key_tol)
        p = float(np.mean(stat > tol))
        arr = np.stack([q.v.reshape(-1, 3) for q in per_round])
        dev = np.abs(arr - arr.mean(axis=0)).max(axis=0)
        outcome = judge(float(dev.max()), tol)
        self.limits[f"{run}:{sid}"] = tol
        self.risks[f"{run}:{sid}"] = {"false_fail": p, "tolerance": "round_tol", "auto": auto, "limit_mm": tol,
                                      **({"recipe_default": float(np.mean(stat > default))} if auto else {})}
        self.rounds_dev[run if run != "consistency-check" else "consistency-out"] = dict(zip(names, dev))
        self.step(run, sid, "average", outcome, f"{len(names)} points, mean of {len(per_round)} rounds; max |deviation "
                  f"from mean| {dev.max():.4f} mm (tolerance {tol:.4g} mm per axis{', auto at 1 %' if auto else ''}; "
                  f"false-fail {100 * p:.1f} %)")
        return dict(zip(names, split(m)))

    def publish(self, run, sid, field, pts):
        """Publish the mean of rounds; a field whose averaging failed is published (later
        steps use it) and its publish step fails, so the campaign does."""
        self.fields[field] = {n: q.v for n, q in pts.items()}
        self.sigma[field] = {n: q.sigma() for n, q in pts.items()}
        w = max(((n, float(s.max())) for n, s in self.sigma[field].items()), key=lambda x: x[1])
        failed = self.steps[-1][2] == "average" and self.steps[-1][3] == "fail"
        self.step(run, sid, "publish", "fail" if failed else "pass", f"published field '{field}' ({len(pts)} "
                  f"points){' although its averaging failed' if failed else ''}; largest standard "
                  f"uncertainty {w[1]:.4f} mm ({w[0]}; U = {2 * w[1]:.4f} mm, k = 2)")
        return stored(pts)

    def located(self, run, sid, rounds, nominal, fit_names, targets, p, contain=True):
        """A best fit per round (locate or transfer): outcomes, containment, conditioning, risk."""
        fits, carried, res, outcomes, outside, ill = [], [], [], [], {}, 0.0
        for k, r in enumerate(rounds, start=1):
            f = Fit([r[n] for n in fit_names], [nominal(k)[n] for n in fit_names])
            o = worst(judge(f.rms, p["fit_rms_tol_mm"]), judge(f.max, p["fit_max_tol_mm"]))
            outcomes.append(o)
            fits.append(f)
            tg = f.targets([r[n] for n in targets])
            carried.append(dict(zip(targets, tg)))
            res.append(f.residuals())
            self.fits.append((run, sid, None, k, f.n, 3 * f.n - 6, f.rms, f.max, o, fit_names, f.e))
            tgx = np.array([q.v for q in tg])
            pred, cond = f.predicted_mm(tgx)
            if cond > 1000 or pred > p["fit_max_tol_mm"]:
                ill = max(ill, pred)
            if contain:
                for n, d in zip(targets, containment(f.b, tgx)):
                    if d > 0:
                        outside[n] = max(outside.get(n, 0.0), d)
        risk = fit_risk((run, sid, "fit"), res, p["fit_rms_tol_mm"], p["fit_max_tol_mm"])
        self.risks[f"{run}:{sid}"] = {"false_fail": risk, "tolerance": "rms_tol, max_tol", "auto": False}
        outcome = worst(*outcomes, *(["warn"] if outside or ill else []))
        msg = (f"fit on {', '.join(fit_names)}: RMS max {max(f.rms for f in fits):.4f} mm, max |e| "
               f"{max(f.max for f in fits):.4f} mm over {len(fits)} rounds; false-fail {100 * risk:.1f} %")
        if ill:
            msg += f"; ill-conditioned: predicted error {ill:.3g} mm"
        if outside:
            msg += "; containment warning (Abbe): " + ", ".join(f"{n} by {d:.0f} mm" for n, d in outside.items())
            self.outside += [(run, sid, n, d) for n, d in outside.items()]
        self.step(run, sid, "locate" if contain else "transfer", outcome, msg)
        return carried, fits

    def run(self):
        for run in self.procs:
            for st in self.procs[run]["stations"]:
                self.step(run, f"setup-{st.lower()}", "station", "pass", f"station {st} set up")
        # external field
        run, p = "external-field", self.P("external-field")
        up = self.level(run, "OUT", "level-out")
        rs = self.measure(run, "OUT", "measure-out")
        tb1, tb2 = p["direction_points"]
        per = [stack(framed(up, r[tb1], r[tb2], [r[n] for n in p["outer_ers"]], p["origin"])) for r in rs]
        self.step(run, "frame-out", "frame", "pass", f"frame from level + {tb1}/{tb2}")
        pts = self.average(run, "average-out", per, p["outer_ers"], p.get("round_tol_mm", 0.05), 0.05)
        external = self.publish(run, "publish-external", "external", pts)
        # method 1
        run, p = "inner-field-multipoint", self.P("inner-field-multipoint")
        rs = self.measure(run, "IN", "measure-in")
        carried, _ = self.located(run, "locate-in", rs, lambda k: external, p["outer_ers"], p["inner_ers"], p)
        per = [stack([c[n] for n in p["inner_ers"]]) for c in carried]
        pts = self.average(run, "average-in", per, p["inner_ers"], p.get("round_tol_mm", 0.10), 0.10)
        inner = {"multipoint": self.publish(run, "publish-inner", "inner/multipoint", pts)}
        # method 2
        run, p = "inner-field-two-point-level", self.P("inner-field-two-point-level")
        up = self.level(run, "IN", "level-in")
        rs = self.measure(run, "IN", "measure-in")
        per = [stack(framed(up, r[tb1], r[tb2], [r[n] for n in p["inner_ers"]], p["origin"])) for r in rs]
        self.step(run, "frame-in", "frame", "pass", f"frame from level + {tb1}/{tb2}")
        pts = self.average(run, "average-in", per, p["inner_ers"], p.get("round_tol_mm", 0.10), 0.10)
        inner["two-point-level"] = self.publish(run, "publish-inner", "inner/two-point-level", pts)
        # method 3
        run, p = "inner-field-two-station", self.P("inner-field-two-station")
        ra = self.measure(run, "A", "measure-a")
        up = self.level(run, "B", "level-b")
        rb = self.measure(run, "B", "measure-b")
        carried, _ = self.located(run, "transfer-a-to-b", ra, lambda k: rb[k - 1], p["inner_ers"], [tb1], p,
                                  contain=False)
        per = [stack(framed(up, c[tb1], b[tb2], [b[n] for n in p["inner_ers"]], p["origin"]))
               for c, b in zip(carried, rb)]
        self.step(run, "frame-b", "frame", "pass", f"frame from level + {tb1} (carried)/{tb2}")
        pts = self.average(run, "average-b", per, p["inner_ers"], p.get("round_tol_mm", 0.10), 0.10)
        inner["two-station"] = self.publish(run, "publish-inner", "inner/two-station", pts)
        # consistency
        run, p = "consistency-check", self.P("consistency-check")
        ro = self.measure(run, "OUT", "measure-out")
        carried, _ = self.located(run, "locate-out", ro, lambda k: external, p["outer_ers"], p["check_points"], p)
        out_rounds = [stack([c[n] for n in p["check_points"]]) for c in carried]
        outside = self.average(run, "average-out", out_rounds, p["check_points"], p.get("round_tol_mm", 0.10), 0.10)
        ri = self.measure(run, "IN", "measure-in")
        self.consist(run, p, ri, outside, [dict(zip(p["check_points"], split(q))) for q in out_rounds], inner)
        return self

    def consist(self, run, p, ri, out_pts, out_rounds, inner):
        checks, ref = p["check_points"], p["inner_ers"]
        outcomes, parts = [], []
        for m in p["methods"]:
            nominal = inner[m]
            in_rounds, fit_out = [], []
            for k, r in enumerate(ri, start=1):
                f = Fit([r[n] for n in ref], [nominal[n] for n in ref])
                o = worst(judge(f.rms, p["fit_rms_tol_mm"]), judge(f.max, p["fit_max_tol_mm"]))
                fit_out.append(o)
                self.fits.append((run, "consistency", m, k, f.n, 3 * f.n - 6, f.rms, f.max, o, ref, f.e))
                in_rounds.append(dict(zip(checks, f.targets([r[n] for n in checks]))))
            in_pts = dict(zip(checks, split(mean([stack([rd[n] for n in checks]) for rd in in_rounds]))))
            rows, diffs = {}, []
            for n in checks:
                o = np.array([rd[n].v for rd in out_rounds])
                i = np.array([rd[n].v for rd in in_rounds])
                md = i.mean(axis=0) - o.mean(axis=0)
                both = np.vstack([o, i])
                mx = both.max(axis=0) - both.min(axis=0)
                ok = (np.abs(md) <= p["mean_tol_mm"]) & (mx <= p["all_tol_mm"])
                d = minus(in_pts[n], out_pts[n])
                diffs.append(d)
                u_in, u_out = in_pts[n].sigma(), out_pts[n].sigma()
                en = np.abs(md) / (2 * np.sqrt(u_in ** 2 + u_out ** 2))
                rows[n] = {"mean_diff": md.tolist(), "max_diff": mx.tolist(), "mean_in": i.mean(axis=0).tolist(),
                           "mean_out": o.mean(axis=0).tolist(),
                           "max_dev_in": np.abs(i - i.mean(axis=0)).max(axis=0).tolist(),
                           "outcome": "pass" if ok.all() else "fail",
                           "failed": ["xyz"[a] for a in range(3) if not ok[a]],
                           "En": en.tolist(), "u_in": u_in.tolist(), "u_out": u_out.tolist(),
                           "u_diff": d.sigma().tolist()}
            values = [rd[n] for rd in (*out_rounds, *in_rounds) for n in checks]
            y = draws((run, "consistency", m, "mean_tol, all_tol"), stack([*diffs, *values]))
            k3 = 3 * len(checks)
            mean_stat = np.abs(y[:, :k3]).max(axis=1)
            v = y[:, k3:].reshape(len(y), len(out_rounds) + len(in_rounds), len(checks), 3)
            all_stat = (v.max(axis=1) - v.min(axis=1)).reshape(len(y), -1).max(axis=1)
            risk = float(np.mean((mean_stat > p["mean_tol_mm"]) | (all_stat > p["all_tol_mm"])))
            self.risks[f"{run}:consistency:{m}"] = {"false_fail": risk, "tolerance": "mean_tol, all_tol", "auto": False}
            m_out = worst(*(r_["outcome"] for r_ in rows.values()), *fit_out)
            outcomes.append(m_out)
            self.consistency[m] = {"points": rows, "outcome": m_out}
            parts.append(f"{m}: means within {max(max(np.abs(r_['mean_diff'])) for r_ in rows.values()):.3f} mm, all "
                         f"within {max(max(r_['max_diff']) for r_ in rows.values()):.3f} mm ({m_out}), largest En "
                         f"{max(max(r_['En']) for r_ in rows.values()):.2f}; false-fail {100 * risk:.1f} %")
        self.agree(p["methods"], ref, inner)
        bad = [k for k, a in self.agreement.items() if a["joint"]["outcome"] == "fail"]
        parts.append("the inner-field methods agree within their uncertainty (1 % false-fail)" if not bad else
                     "the inner-field methods disagree beyond their uncertainty: " + ", ".join(bad))
        self.step(run, "consistency", "consistency", worst(*outcomes), "; ".join(parts))

    def agree(self, methods, names, inner):
        from scipy.special import gammaincinv

        for i, a in enumerate(methods):
            for b in methods[i + 1:]:
                rows = {}
                for n in names:
                    diff = self.fields["inner/" + b][n] - self.fields["inner/" + a][n]
                    U = 2 * np.sqrt(self.sigma["inner/" + a][n] ** 2 + self.sigma["inner/" + b][n] ** 2)
                    en = np.abs(diff) / U
                    rows[n] = {"diff": diff.tolist(), "En": en.tolist(), "outcome": "pass" if en.max() <= 1 else "fail"}
                d = minus(stack([inner[b][n] for n in names]), stack([inner[a][n] for n in names]))
                C = d.cov()
                d2 = float(d.v @ np.linalg.lstsq(C, d.v, rcond=None)[0])
                dof = int(np.linalg.matrix_rank(C))
                limit = float(2 * gammaincinv(dof / 2, 0.99))
                self.agreement[f"{b} - {a}"] = {"points": rows, "joint": {
                    "d2": d2, "dof": dof, "limit": limit, "outcome": "pass" if d2 <= limit else "fail"}}

    @property
    def verdict(self):
        return worst(*(s[3] for s in self.steps))

    def campaign_risk(self):
        out = 1.0
        for r in self.risks.values():
            out *= 1.0 - r["false_fail"]
        return 1.0 - out


# ------------------------------------------------------------------ report and signature


def workbook_bytes(c: Campaign, signer: dict) -> bytes:
    from openpyxl import Workbook
    from openpyxl.chart import BarChart, Reference

    wb = Workbook()
    ws = wb.active
    ws.title = "Summary"
    man = c.man
    n_by = {o: sum(1 for s in c.steps if s[3] == o) for o in ORDER}
    for row in (("Laser-tracker accuracy field report",), (), (c.verdict.upper(),),
                (f"Overall verdict {c.verdict.upper()}: {n_by['pass']} steps passed, {n_by['warn']} warned, "
                 f"{n_by['fail']} failed",),
                ("Verdict rule", "the worst outcome of all steps (pass < warn < fail)"), (),
                ("Campaign", man["campaign"], None, None, "Site", man.get("site")),
                ("Operator", man["operator"]["name"], None, None, "Operator id", man["operator"]["id"]),
                ("Instrument", man["instrument"].get("model"), None, None, "Instrument serial",
                 str(man["instrument"].get("serial"))),
                ("Audit-chain head", c.audit[-1][4]), (),
                ("Consistency inside vs outside per inner-field method (mm)",),
                ("Method", "Outcome", "Check points", "Largest |mean inside - mean outside|", None, "mean_tol",
                 "Largest mutual difference", "all_tol")):
        ws.append(list(row))
    p = c.P("consistency-check")
    for m, res in c.consistency.items():
        ws.append([m, res["outcome"], len(res["points"]),
                   max(max(np.abs(r["mean_diff"])) for r in res["points"].values()), None, p["mean_tol_mm"],
                   max(max(r["max_diff"]) for r in res["points"].values()), p["all_tol_mm"]])
    ws.append([])
    ws.append(["Procedures run"])
    ws.append(["Procedure"])
    for run in c.procs:
        ws.append([run])
    ws.append([])
    ws.append(["Steps and their outcome"])
    ws.append(["Procedure", "Step", "Kind", "Outcome", "Message"])
    for proc, sid, kind, o, msg in c.steps:
        ws.append([proc, sid, kind, o.upper() if o != "pass" else o, msg])
    ws.append([])
    ws.append(["Decision rule of every judged step (mm)"])
    ws.append(["Procedure:step", "Tolerance", "Decision rule"])
    for k, lim in c.limits.items():
        ws.append([k, lim, f"<= {lim:g} mm passes; over 0.8 x {lim:g} mm warns; over {lim:g} mm fails"])
    ws.append([])
    ws.append(["Decision rule", "simple (ISO 14253-1 without a guard band)"])
    ws.append(["Campaign false-fail risk", c.campaign_risk()])
    ws.append(["Tolerance (procedure:step[:method])", "Limits", "Limit set by", "False-fail probability",
               "Recipe default would fail"])
    for k, r in c.risks.items():
        ws.append([k, r["tolerance"], "auto" if r["auto"] else "recipe", r["false_fail"], r.get("recipe_default")])

    titles = {"external": ("External field", "Table 1: external field", "external-field"),
              "inner/multipoint": ("Inner multipoint", "Table 2: inner field, method multipoint",
                                   "inner-field-multipoint"),
              "inner/two-point-level": ("Inner two-point-level", "Table 3: inner field, method two-point-level",
                                        "inner-field-two-point-level"),
              "inner/two-station": ("Inner two-station", "Table 4: inner field, method two-station",
                                    "inner-field-two-station")}
    for field, pts in c.fields.items():
        title, table, run = titles[field]
        ws = wb.create_sheet(title)
        lim = next(v for k, v in c.limits.items() if k.startswith(run + ":"))
        for row in ((table + ": ERS nominal coordinates and round deviations",), (), ("Field", field),
                    ("Procedure", run), ("Round tolerance", lim), (),
                    ("Point", "X", "Y", "Z", "max |dX|", "max |dY|", "max |dZ|", "Outcome")):
            ws.append(list(row))
        for n, v in pts.items():
            dev = c.rounds_dev[run][n]
            ws.append([n, *v.tolist(), *dev.tolist(), judge(float(dev.max()), lim)])
        ws.append([])
        ws.append([table + ", stated uncertainty: sigma (k = 1) per axis; U = 2 sigma (k = 2), mm"])
        ws.append(["Point", "sigma x", "sigma y", "sigma z", "U x (k=2)", "U y (k=2)", "U z (k=2)"])
        for n, s in c.sigma[field].items():
            ws.append([n, *s.tolist(), *(2 * s).tolist()])

    ws = wb.create_sheet("Consistency")
    ws.append(["Consistency check: inside vs outside (tables 5-7)"])
    ws.append(["Table 5: check points measured from outside (mm)"])
    ws.append(["Point", None, "X", "Y", "Z", "max |dX|", "max |dY|", "max |dZ|"])
    first = next(iter(c.consistency.values()))["points"]
    for n, r in first.items():
        ws.append([n, None, *r["mean_out"], *c.rounds_dev["consistency-out"][n].tolist()])
    ws.append(["Table 6: check points measured from inside, per method (mm)"])
    ws.append(["Method", "Point", "X", "Y", "Z", "max |dX|", "max |dY|", "max |dZ|"])
    for m, res in c.consistency.items():
        for n, r in res["points"].items():
            ws.append([m, n, *r["mean_in"], *r["max_dev_in"]])
    ws.append(["Table 7: differences inside - outside (mm)"])
    ws.append(["Method", "Point", "mean dX", "mean dY", "mean dZ", "max mutual dX", "max mutual dY",
               "max mutual dZ", "Outcome (failed axes)"])
    for m, res in c.consistency.items():
        for n, r in res["points"].items():
            ws.append([m, n, *r["mean_diff"], *r["max_diff"], r["outcome"] + (f" ({' '.join(r['failed'])})"
                                                                                if r["failed"] else "")])
    ws.append(["Table 8: En per method, check point and axis (U = 2 sigma)"])
    ws.append(["Method", "Point", "En x", "En y", "En z", "sigma inside x", "sigma inside y", "sigma inside z",
               "sigma outside x", "sigma outside y", "sigma outside z", "Outcome (axes with En > 1)"])
    for m, res in c.consistency.items():
        for n, r in res["points"].items():
            bad = [a for a, e in zip("xyz", r["En"]) if e > 1]
            ws.append([m, n, *r["En"], *r["u_in"], *r["u_out"], f"EN > 1 ({' '.join(bad)})" if bad else "pass"])
    ws.append(["Agreement of the inner-field methods (difference, En; joint chi-square at 99 %)"])
    ws.append(["Pair", "Point", "dX", "dY", "dZ", "En x", "En y", "En z", "Outcome"])
    for pair, a in c.agreement.items():
        for n, r in a["points"].items():
            ws.append([pair, n, *r["diff"], *r["En"], r["outcome"]])
        j = a["joint"]
        ws.append([pair, "joint", j["d2"], j["dof"], j["limit"], None, None, None, j["outcome"]])
    start = ws.max_row + 2
    ws.cell(start, 1, "Chart data: mean inside - outside (mm)")
    ws.append(["Point / axis", *c.consistency, "+mean_tol", "-mean_tol"])
    for n in first:
        for a in range(3):
            ws.append([f"{n} {'xyz'[a]}", *(res["points"][n]["mean_diff"][a] for res in c.consistency.values()),
                       p["mean_tol_mm"], -p["mean_tol_mm"]])
    end = ws.max_row
    ws.append([])
    ws.append(["Chart data: largest mutual difference (mm)"])
    ws.append(["Point / axis", *c.consistency, "+all_tol"])
    start2 = ws.max_row
    for n in first:
        for a in range(3):
            ws.append([f"{n} {'xyz'[a]}", *(res["points"][n]["max_diff"][a] for res in c.consistency.values()),
                       p["all_tol_mm"]])
    for (r0, r1, cols, anchor) in ((start + 1, end, 2 + len(c.consistency), "M2"),
                                   (start2, ws.max_row, 1 + len(c.consistency) + 1, "M30")):
        ch = BarChart()
        ch.add_data(Reference(ws, min_col=2, min_row=r0, max_col=cols, max_row=r1), titles_from_data=True)
        ch.set_categories(Reference(ws, min_col=1, min_row=r0 + 1, max_row=r1))
        ws.add_chart(ch, anchor)

    ws = wb.create_sheet("Fits")
    ws.append(["Fits, one row per round (mm)"])
    ws.append(["Procedure", "Step", "Method", "Round", "Points", "DOF", "RMS", "Max |residual|", "Outcome",
               "Free parameters"])
    for f in c.fits:
        ws.append([*f[:9], "tx ty tz rx ry rz"])
    ws.append([])
    ws.append(["Residuals per point: transformed measured minus nominal (mm)"])
    ws.append(["Procedure", "Step", "Method", "Round", "Point", "dX", "dY", "dZ", "|e|"])
    for f in c.fits:
        for n, e in zip(f[9], f[10]):
            ws.append([f[0], f[1], f[2], f[3], n, *e.tolist(), float(np.linalg.norm(e))])
    ws.append([])
    ws.append(["Containment warnings: targets outside the convex hull of the fit points"])
    ws.append(["Procedure", "Step", "Target", "Outside by (mm)"])
    for row in c.outside:
        ws.append(list(row))

    ws = wb.create_sheet("Imports")
    ws.append(["Import", "Procedure", "Station", "Format", "Source file", "File SHA-256"])
    for row in c.imports:
        ws.append(list(row))
    ws = wb.create_sheet("Observations")
    ws.append(["Obs id", "Procedure", "Station", "Import", "Round", "Point", "X", "Y", "Z", "Line", "Col.",
               "Source text"])
    for i, row in enumerate(c.observations, start=1):
        ws.append([i, *row])
    ws = wb.create_sheet("Audit")
    ws.append(["Seq", "Time (UTC)", "Action", "Detail", "Hash", "Previous hash"])
    for row in c.audit:
        ws.append(list(row))
    ws = wb.create_sheet("Signature")
    ws.append(["Signature"])
    ws.append(["Campaign", man["campaign"]])
    ws.append(["Audit-chain head", c.audit[-1][4]])
    ws.append(["Meaning", "Printed name", "Signer id", "Key id", "Signed at (UTC)"])
    ws.append(["prepared", signer["name"], signer["id"], signer["key_id"], signer["at"]])
    buf = io.BytesIO()
    wb.save(buf)
    return buf.getvalue()


def main(argv: list[str]) -> None:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

    key = Ed25519PrivateKey.generate()  # one key per process (fieldcal unlocks one per worker)
    pub = key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw)
    signer = {"name": "Minimal Signer", "id": "minimal", "key_id": hashlib.sha256(pub).hexdigest()[:16]}
    out = []
    for d in argv:
        folder = Path(d)
        c = Campaign(folder).run()
        signer["at"] = datetime.now(UTC).isoformat()
        data = workbook_bytes(c, signer)
        (folder / "minimal-report.xlsx").write_bytes(data)
        sig = key.sign(data)
        (folder / "minimal-report.xlsx.sig").write_bytes(sig)
        out.append({"folder": d, "verdict": c.verdict, "sha256": hashlib.sha256(data).hexdigest(),
                    "steps": {f"{s[0]}:{s[1]}": s[3] for s in c.steps},
                    "fields": {f: {n: v.tolist() for n, v in pts.items()} for f, pts in c.fields.items()},
                    "sigma": {f: {n: v.tolist() for n, v in pts.items()} for f, pts in c.sigma.items()},
                    "limits": c.limits, "risks": {k: r["false_fail"] for k, r in c.risks.items()},
                    "campaign_risk": c.campaign_risk(),
                    "consistency": {m: {n: {k: r[k] for k in ("mean_diff", "max_diff", "En")}
                                        for n, r in res["points"].items()} for m, res in c.consistency.items()},
                    "agreement": {k: a["joint"]["d2"] for k, a in c.agreement.items()}})
    print(json.dumps({"campaigns": out}))


if __name__ == "__main__":
    main(sys.argv[1:])
