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
- the risk of every tolerance with fieldcal's estimators (docs/uncertainty.md §4), written
  here from their definitions: the conditional estimator of a union of linear events (1,000
  draws) for a largest |value| (round deviations, consistency means and all 2N values per
  method), directional simulation with the radial part exact (4,000 directions) for a best
  fit's RMS and largest residual (locate, transfer, and the consistency check's inside fit
  per method), seeded from a digest of the covariance; `auto` (or `auto P%`) for every
  tolerance: one auto limit solved for P(step fails) = p, two scaled from their own (1 - p)
  quantiles by a common factor; the recipe's default beside it; the campaign's 1 - prod(1 - p)
  over all of them. The script's covariances equal fieldcal's to about 1e-8 (central
  differences), so the digests, and with them the draws, differ: the risks and auto limits
  agree within their standard errors, not to the bit;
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
import re
import sys
from datetime import UTC, datetime
from itertools import combinations
from pathlib import Path

import numpy as np
import yaml
from scipy.special import erfc, gammaincc, gammaincinv, ndtri

ARCSEC = np.pi / 648000.0
WARN = 0.8
N_UNION = 1000     # draws of the union estimator (as fieldcal)
N_RADIAL = 4000    # directions of the radial estimator (as fieldcal)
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


# ------------------------------------------------------------------ risk (docs/uncertainty.md §4)
# Every limited statistic is positively homogeneous in Gaussian errors y = L z. A largest
# |linear form| (round deviations, consistency means and differences) uses the conditional
# estimator of a union of linear events (Adler, Blanchet and Liu 2012): event j with its exact
# normal-tail probability P_j, S = sum P_j; draw j with P_j / S (stratified), z given the event,
# count the events N that occur; S / N is unbiased. A best fit's RMS and largest residual use
# directional simulation: P(stat > t) = E_u[Q_r(t / stat(L u))], Q_r the chi_r survival
# function. Seeded from a digest of the covariance, as fieldcal seeds them.


def seed_of(*parts):
    """A seed from the shapes of arrays and strings, never their values (common random numbers,
    as fieldcal: a covariance differing in its last digits draws the same normals)."""
    h = hashlib.sha256()
    for p in parts:
        h.update((f"array{np.shape(p)}" if isinstance(p, np.ndarray) else str(p)).encode())
        h.update(b"\0")
    return int.from_bytes(h.digest()[:8], "little")


def factor(cov):
    """The symmetric square root L (k, k) of cov (unique, smooth in cov)."""
    c = 0.5 * (cov + cov.T)
    if not c.size or not np.any(c):
        return np.zeros((len(c), 0))
    w, v = np.linalg.eigh(c)
    keep = w > w.max() * 1e-12
    vk = v[:, keep]
    return (vk * np.sqrt(w[keep])) @ vk.T


class Union:
    """P(some |row_j . y| > limits[group_j]) for y ~ N(0, cov)."""

    def __init__(self, cov, rows, groups, n=N_UNION):
        A = rows @ factor(cov)
        s = np.linalg.norm(A, axis=1)
        self.live = s > 0
        self.A, self.s, self.groups, self.n = A[self.live], s[self.live], np.asarray(groups)[self.live], n
        rng = np.random.default_rng(seed_of(cov, rows, "union"))
        z0 = rng.standard_normal((n, A.shape[1]))
        self.u, self.sign = rng.random(n), np.where(rng.random(n) < 0.5, -1.0, 1.0)
        self.v = (np.arange(n) + rng.random()) / n
        self.y0 = z0 @ self.A.T
        self.g = (self.A / self.s[:, None]) @ self.A.T
        self.sigma = float(np.sqrt(max(np.diag(cov).max(), 0.0))) if len(cov) else 0.0

    def p(self, limits):
        t = np.asarray(limits, dtype=float)[self.groups]
        if not len(t):
            return 0.0, 0.0
        c = t / self.s
        pj = erfc(c / np.sqrt(2))
        S = float(pj.sum())
        if S == 0.0:
            return 0.0, 0.0
        j = np.minimum(np.searchsorted(np.cumsum(pj) / S, self.v, side="right"), len(pj) - 1)
        x = -ndtri(self.u * pj[j] / 2) * self.sign  # |N(0, 1)| > c_j, its sign
        x = np.where(np.isfinite(x), x, c[j] * self.sign)
        y = self.y0 + self.g[j] * (x - self.y0[np.arange(self.n), j] / self.s[j])[:, None]
        est = S / np.maximum(np.count_nonzero(np.abs(y) > t, axis=1), 1)
        return float(min(est.mean(), 1.0)), float(est.std() / np.sqrt(self.n))

    def bracket(self, scale, fixed, p):
        """(lo, hi, slope) of the lam with P = p, limit g being lam * scale[g] (> 0) or fixed[g]:
        max P_j <= P <= sum P_j; hi where the sum is p (Newton on logs), slope d log sum / d log lam."""
        scale, fixed = np.asarray(scale, float)[self.groups], np.asarray(fixed, float)[self.groups]
        on = scale > 0
        q = p - float(erfc(fixed[~on] / self.s[~on] / np.sqrt(2)).sum())
        if not on.any() or not q > 0:
            return None
        k = scale[on] / self.s[on]
        lo = -ndtri(p / 2) / k.min()
        hi = -ndtri(q / (2 * len(k))) / k.min()
        ll, best = np.log(hi), (hi, None)
        for _ in range(8):
            xk = np.exp(ll) * k
            tot = float(erfc(xk / np.sqrt(2)).sum())
            slope = -float((xk * np.exp(-0.5 * xk * xk)).sum()) * np.sqrt(2 / np.pi) / tot if tot > 0 else 0.0
            if not (tot > 0 and slope < 0):
                break
            if tot <= q and (best[1] is None or np.exp(ll) <= best[0]):
                best = (float(np.exp(ll)), slope)
            step = (np.log(tot) - np.log(q)) / slope
            if abs(step) < 1e-9:
                break
            ll -= step
        return min(lo, best[0]), best[0], best[1]


class Radial:
    """P(rms > limits[0] or max > limits[1]) of a best fit's residuals y ~ N(0, cov), stacked
    rounds x points x 3: the largest RMS of a round and the largest residual norm."""

    def __init__(self, cov, rounds, n=N_RADIAL):
        L = factor(cov)
        self.r = L.shape[1]
        rng = np.random.default_rng(seed_of(cov, np.ones(len(cov) // (3 * rounds), bool), rounds, "fit"))
        z = rng.standard_normal((n, max(self.r, 1)))[:, :self.r]
        norm = np.linalg.norm(z, axis=1)
        e = ((z / np.where(norm > 0, norm, 1.0)[:, None]) @ L.T).reshape(n, rounds, -1, 3)
        sq = np.einsum("nrpa,nrpa->nrp", e, e)
        self.stats = np.sqrt(sq.mean(axis=2).max(axis=1)), np.sqrt(sq.max(axis=(1, 2)))
        self.n = n
        self.sigma = float(np.sqrt(max(np.diag(cov).max(), 0.0))) if len(cov) else 0.0

    def p(self, limits):
        if self.r == 0:
            return 0.0, 0.0
        h = np.max([s / t for s, t in zip(self.stats, limits)], axis=0)
        with np.errstate(divide="ignore"):
            q = gammaincc(self.r / 2, 0.5 * np.where(h > 0, 1.0 / h, np.inf) ** 2)
        return float(q.mean()), float(q.std() / np.sqrt(self.n))


def solve(prob, p, start, rtol=1e-4, bracket=None):
    """lam with prob(lam) = p (prob decreasing): from a bracket (lo, hi, slope) by steps down
    from hi along the slope, else by factors of 2 from start; then false position (Illinois) on
    log prob against log lam, until the bracket is under rtol or the secant puts the root within
    rtol / 4 of the last point; the root of the secant through the final bracket."""
    f = lambda x: np.log(max(prob(float(np.exp(x))), 1e-300)) - np.log(p)  # noqa: E731
    a = None
    if bracket is not None:
        lo, hi, slope = bracket
        b = float(np.log(hi))
        fb = f(b)
        if fb <= 0 and slope is not None and slope < 0:
            for _ in range(3):
                x = b - 1.25 * fb / slope - rtol
                fx = f(x)
                if fx >= 0:
                    a, fa = x, fx
                    break
                b, fb = x, fx
        if a is None and fb <= 0:
            a = min(float(np.log(lo)), b)
            fa = f(a) if a < b else fb
    if a is None:
        if bracket is None:
            b = float(np.log(start))
            fb = f(b)
        a, fa = b, fb
    while fb > 0:
        a, fa, b = b, fb, b + np.log(2.0)
        fb = f(b)
    while fa < 0:
        b, fb, a = a, fa, a - np.log(2.0)
        fa = f(a)
    side, wa, wb = 0, fa, fb  # wa, wb: the values false position steers by (Illinois)
    for _ in range(60):
        if b - a < rtol or fa == fb:
            break
        x = b - wb * (b - a) / (wb - wa)
        fx = f(x)
        if fx == 0:
            return float(np.exp(x))
        near = abs(fx) * (b - a) < 0.25 * rtol * abs(fb - fa)
        if fx > 0:
            a, fa, wa, wb, side = x, fx, fx, wb / 2 if side == 1 else wb, 1
        else:
            b, fb, wb, wa, side = x, fx, fx, wa / 2 if side == -1 else wa, -1
        if near:
            break
    return float(np.exp(b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)))


def auto_p(value):
    """None for a number, else the false-fail probability of auto (1 %) or auto 0.5%."""
    m = re.fullmatch(r"\s*auto\s*(?:\(?\s*([0-9]*\.?[0-9]+)\s*%\s*\)?)?\s*", value, re.IGNORECASE) \
        if isinstance(value, str) else None
    return None if m is None else FALSE_FAIL if m.group(1) is None else float(m.group(1)) / 100


def decide(est, values, defaults, share=1):
    """The limits (mm) of a step's tolerances (numbers or auto) and their risk. One auto limit:
    P(step fails) = p with the others as given; several: each its statistic's own (1 - p)
    quantile times a common factor, so that the step fails with p."""
    ps = {q for q in map(auto_p, values) if q is not None}
    fixed = [None if auto_p(v) is not None else float(v) for v in values]
    auto = [i for i, f in enumerate(fixed) if f is None]
    limits = list(fixed)
    if auto:
        (target,) = ps
        target = 1.0 - (1.0 - target) ** (1.0 / share)  # the step's p over its `share` auto decisions
        inf = float("inf")

        def factor(scale, given, start):  # lam: limit i is lam * scale[i] (> 0) or given[i]
            lims = lambda lam: [lam * c if c > 0 else g for c, g in zip(scale, given)]  # noqa: E731
            br = est.bracket(scale, [g if c == 0 else 0.0 for c, g in zip(scale, given)], target) \
                if hasattr(est, "bracket") else None
            return solve(lambda lam: est.p(lims(lam))[0], target, start, bracket=br)

        base, start = [1.0 if f is None else 0.0 for f in fixed], 3.0 * est.sigma
        if len(auto) > 1:
            for i in auto:
                base[i] = factor([1.0 if j == i else 0.0 for j in range(len(fixed))], [inf] * len(fixed), start)
            start = 1.0
        lam = factor(base, [inf if f is None else f for f in fixed], start)
        limits = [lam * base[i] if f is None else f for i, f in enumerate(fixed)]
    p, se = est.p(limits)
    r = {"false_fail": target if auto else sig6(p), "se": sig6(se), "limits": limits, "auto": bool(auto)}
    if auto:
        r["recipe_default"] = sig6(est.p([d if f is None else f for d, f in zip(defaults, fixed)])[0])
        # the limits' relative standard error: p's, over the slope of log p against log limit
        slope = np.log(est.p([1.01 * x if f is None else f for x, f in zip(limits, fixed)])[0] / p) / np.log(1.01)
        r["limit_rel_se"] = float(se / p / abs(slope))
    return r


def sig6(x):
    return float(f"{x:.6g}")


def max_abs_est(q):
    """The largest |component| of q's errors (round deviations)."""
    k = len(q.v)
    return Union(q.cov(), np.eye(k), np.zeros(k, dtype=int))


def consistency_est(q, n_checks, n_values):
    """|mean difference| per check point and axis (limit 0), every two of the 2N values (limit 1)."""
    k, size = 3 * n_checks, len(q.v)
    rows = [np.eye(size)[:k]]
    for c in range(k):
        for a, b in combinations(range(n_values), 2):
            w = np.zeros(size)
            w[k + a * k + c], w[k + b * k + c] = 1.0, -1.0
            rows.append(w[None])
    rows = np.vstack(rows)
    return Union(q.cov(), rows, np.r_[np.zeros(k, dtype=int), np.ones(len(rows) - k, dtype=int)])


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
        self.limits, self.auto_limits, self.method_limits = {}, {}, {}
        self.consistency, self.agreement = {}, {}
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

    def risk(self, key, tolerance, names, est, values, defaults, share=1):
        """Decide a step's limits (numbers or auto) and keep their risk under key."""
        r = decide(est, values, defaults, share)
        self.risks[key] = {"tolerance": tolerance, **r}
        if r["auto"]:
            self.auto_limits[key] = {n: lim for n, lim, v in zip(names, r["limits"], values) if auto_p(v) is not None}
            self.auto_limits[key]["rel_se"] = r["limit_rel_se"]
        return r

    def average(self, run, sid, per_round, names, key_tol, default):
        """Mean of rounds, its round tolerance (a number or auto) and the published points'
        first order."""
        m = mean(per_round)
        r = self.risk(f"{run}:{sid}", "round_tol", ["round_tol"], max_abs_est(stack([minus(q, m) for q in per_round])),
                      [key_tol], [default])
        tol, p = r["limits"][0], r["false_fail"]
        arr = np.stack([q.v.reshape(-1, 3) for q in per_round])
        dev = np.abs(arr - arr.mean(axis=0)).max(axis=0)
        outcome = judge(float(dev.max()), tol)
        self.limits[f"{run}:{sid}"] = tol
        self.rounds_dev[run if run != "consistency-check" else "consistency-out"] = dict(zip(names, dev))
        self.step(run, sid, "average", outcome, f"{len(names)} points, mean of {len(per_round)} rounds; max |deviation "
                  f"from mean| {dev.max():.4f} mm (tolerance {tol:.4g} mm per axis"
                  f"{f', auto at {100 * p:g} %' if r['auto'] else ''}; false-fail {100 * p:.1f} %)")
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

    def fit_limits(self, key, p, rounds, fits, share=1):
        """rms_tol, max_tol of best fits over their rounds (numbers or auto) and their risk."""
        r = self.risk(key, "rms_tol, max_tol", ["rms_tol", "max_tol"],
                      Radial(stack([f.residuals() for f in fits]).cov(), rounds),
                      [p["fit_rms_tol_mm"], p["fit_max_tol_mm"]],
                      [DEFAULTS["fit_rms_tol_mm"], DEFAULTS["fit_max_tol_mm"]], share)
        return r["limits"][0], r["limits"][1], r["false_fail"]

    def located(self, run, sid, rounds, nominal, fit_names, targets, p, contain=True):
        """A best fit per round (locate or transfer): outcomes, containment, conditioning, risk."""
        fits = [Fit([r[n] for n in fit_names], [nominal(k)[n] for n in fit_names]) for k, r in enumerate(rounds, 1)]
        rms_tol, max_tol, risk = self.fit_limits(f"{run}:{sid}", p, len(rounds), fits)
        carried, outcomes, outside, ill = [], [], {}, 0.0
        for k, (r, f) in enumerate(zip(rounds, fits), start=1):
            o = worst(judge(f.rms, rms_tol), judge(f.max, max_tol))
            outcomes.append(o)
            tg = f.targets([r[n] for n in targets])
            carried.append(dict(zip(targets, tg)))
            self.fits.append((run, sid, None, k, f.n, 3 * f.n - 6, f.rms, f.max, o, fit_names, f.e))
            tgx = np.array([q.v for q in tg])
            pred, cond = f.predicted_mm(tgx)
            if cond > 1000 or pred > max_tol:
                ill = max(ill, pred)
            if contain:
                for n, d in zip(targets, containment(f.b, tgx)):
                    if d > 0:
                        outside[n] = max(outside.get(n, 0.0), d)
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
        # the step's auto decisions (per method: means, inside fit) share its p, as fieldcal does
        share = len(p["methods"]) * ((auto_p(p["mean_tol_mm"]) is not None or auto_p(p["all_tol_mm"]) is not None)
                                     + (auto_p(p["fit_rms_tol_mm"]) is not None
                                        or auto_p(p["fit_max_tol_mm"]) is not None))
        for m in p["methods"]:
            nominal = inner[m]
            fits = [Fit([r[n] for n in ref], [nominal[n] for n in ref]) for r in ri]
            in_rounds = [dict(zip(checks, f.targets([r[n] for n in checks]))) for f, r in zip(fits, ri)]
            in_pts = dict(zip(checks, split(mean([stack([rd[n] for n in checks]) for rd in in_rounds]))))
            diffs = [minus(in_pts[n], out_pts[n]) for n in checks]
            values = [rd[n] for rd in (*out_rounds, *in_rounds) for n in checks]
            # the limits first (each may be auto, from this method's field): means and all 2N, the inside fit
            c = self.risk(f"{run}:consistency:{m}", "mean_tol, all_tol", ["mean_tol", "all_tol"],
                          consistency_est(stack([*diffs, *values]), len(checks), len(out_rounds) + len(in_rounds)),
                          [p["mean_tol_mm"], p["all_tol_mm"]], [DEFAULTS["mean_tol_mm"], DEFAULTS["all_tol_mm"]],
                          max(share, 1))
            (mean_tol, all_tol), risk = c["limits"], c["false_fail"]
            rms_tol, max_tol, fit_risk = self.fit_limits(f"{run}:consistency:{m}:fit", p, len(ri), fits,
                                                         max(share, 1))
            self.method_limits[m] = {"mean_tol": mean_tol, "all_tol": all_tol, "rms_tol": rms_tol, "max_tol": max_tol}
            fit_out = []
            for k, f in enumerate(fits, start=1):
                o = worst(judge(f.rms, rms_tol), judge(f.max, max_tol))
                fit_out.append(o)
                self.fits.append((run, "consistency", m, k, f.n, 3 * f.n - 6, f.rms, f.max, o, ref, f.e))
            rows = {}
            for n, d in zip(checks, diffs):
                o = np.array([rd[n].v for rd in out_rounds])
                i = np.array([rd[n].v for rd in in_rounds])
                md = i.mean(axis=0) - o.mean(axis=0)
                both = np.vstack([o, i])
                mx = both.max(axis=0) - both.min(axis=0)
                ok = (np.abs(md) <= mean_tol) & (mx <= all_tol)
                u_in, u_out = in_pts[n].sigma(), out_pts[n].sigma()
                en = np.abs(md) / (2 * np.sqrt(u_in ** 2 + u_out ** 2))
                rows[n] = {"mean_diff": md.tolist(), "max_diff": mx.tolist(), "mean_in": i.mean(axis=0).tolist(),
                           "mean_out": o.mean(axis=0).tolist(),
                           "max_dev_in": np.abs(i - i.mean(axis=0)).max(axis=0).tolist(),
                           "outcome": "pass" if ok.all() else "fail",
                           "failed": ["xyz"[a] for a in range(3) if not ok[a]],
                           "En": en.tolist(), "u_in": u_in.tolist(), "u_out": u_out.tolist(),
                           "u_diff": d.sigma().tolist()}
            m_out = worst(*(r_["outcome"] for r_ in rows.values()), *fit_out)
            outcomes.append(m_out)
            self.consistency[m] = {"points": rows, "outcome": m_out}
            parts.append(f"{m}: means within {max(max(np.abs(r_['mean_diff'])) for r_ in rows.values()):.3f} mm, all "
                         f"within {max(max(r_['max_diff']) for r_ in rows.values()):.3f} mm ({m_out}), largest En "
                         f"{max(max(r_['En']) for r_ in rows.values()):.2f}; false-fail {100 * risk:.1f} %, inside fit "
                         f"{100 * fit_risk:.1f} %")
        self.agree(p["methods"], ref, inner)
        bad = [k for k, a in self.agreement.items() if a["joint"]["outcome"] == "fail"]
        parts.append("the inner-field methods agree within their uncertainty (1 % false-fail)" if not bad else
                     "the inner-field methods disagree beyond their uncertainty: " + ", ".join(bad))
        self.step(run, "consistency", "consistency", worst(*outcomes), "; ".join(parts))

    def agree(self, methods, names, inner):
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
    for m, res in c.consistency.items():
        lim = c.method_limits[m]
        ws.append([m, res["outcome"], len(res["points"]),
                   max(max(np.abs(r["mean_diff"])) for r in res["points"].values()), None, lim["mean_tol"],
                   max(max(r["max_diff"]) for r in res["points"].values()), lim["all_tol"]])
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
    shown = next(iter(c.method_limits.values()))  # the chart's limit lines: the first method's
    start = ws.max_row + 2
    ws.cell(start, 1, "Chart data: mean inside - outside (mm)")
    ws.append(["Point / axis", *c.consistency, "+mean_tol", "-mean_tol"])
    for n in first:
        for a in range(3):
            ws.append([f"{n} {'xyz'[a]}", *(res["points"][n]["mean_diff"][a] for res in c.consistency.values()),
                       shown["mean_tol"], -shown["mean_tol"]])
    end = ws.max_row
    ws.append([])
    ws.append(["Chart data: largest mutual difference (mm)"])
    ws.append(["Point / axis", *c.consistency, "+all_tol"])
    start2 = ws.max_row
    for n in first:
        for a in range(3):
            ws.append([f"{n} {'xyz'[a]}", *(res["points"][n]["max_diff"][a] for res in c.consistency.values()),
                       shown["all_tol"]])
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
                    "limits": c.auto_limits, "method_limits": c.method_limits,
                    "risks": {k: {"false_fail": r["false_fail"], "se": r["se"]} for k, r in c.risks.items()},
                    "campaign_risk": c.campaign_risk(),
                    "consistency": {m: {n: {k: r[k] for k in ("mean_diff", "max_diff", "En")}
                                        for n, r in res["points"].items()} for m, res in c.consistency.items()},
                    "agreement": {k: a["joint"]["d2"] for k, a in c.agreement.items()}})
    print(json.dumps({"campaigns": out}))


if __name__ == "__main__":
    main(sys.argv[1:])
