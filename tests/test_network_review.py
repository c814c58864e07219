"""Review checks of the network adjustment against independent references (docs/network.md)."""

from dataclasses import replace

import numpy as np
import pytest

from fieldcal.core.network import Datum, Options, adjust
from fieldcal.errors import GeometryError
from fieldcal.sim.network import simulate_network


def _scaled_network():
    net, truth = simulate_network(4, 40, seed=9, distances=0, range_scale=True)
    net.shots.hvd[net.shots.station == 1, 2] *= 1 + 20e-6         # ST2 reads 20 ppm long
    nominal = {n: truth.points[j] for j, n in enumerate(net.point_names[:6])}
    return net, nominal


def test_nominal_coordinates_give_the_scale_when_every_station_has_a_range_scale():
    net, nominal = _scaled_network()
    # a free datum carries no scale: refused, saying what is missing
    with pytest.raises(GeometryError, match="scale is not determined"):
        adjust(net, Options(snoop=False))
    # fixed or weighted nominals do: every station's absolute range scale is estimated
    cov = {n: np.eye(3) * 1e-4 for n in nominal}
    for datum in (Datum("fixed", nominal=nominal), Datum("weighted", nominal=nominal, nominal_cov=cov)):
        res = adjust(replace(net, datum=datum), Options(snoop=False))
        sig = np.array([np.sqrt(res.stations_cov[i][-1, -1]) for i in range(4)])
        truth_scale = np.array([0.0, 20e-6, 0.0, 0.0])
        assert np.all(np.abs(res.state.scale - truth_scale) < 4 * sig), (res.state.scale, sig)
        assert sig.max() < 1e-6 and res.global_test["outcome"] == "pass"


# Textbook values of Baarda's B-method (Baarda 1968, "A testing procedure for use in geodetic
# networks", Netherlands Geodetic Commission, Publications on Geodesy 2(5); the same table in
# Caspary 1987, "Concepts of network and deformation analysis", ch. 4): a two-sided test of
# alpha0 = 0.1 % and power beta0 = 80 % give the critical value 3.29 (z(0.9995) = 3.290527) and
# the non-centrality delta0 = 3.2905 + 0.8416 = 4.13, i.e. lambda0 = delta0^2 = 17.07.
def test_critical_values_and_mdb_factor_match_baardas_table():
    from fieldcal.core.network.stats import critical_values

    one = critical_values(alpha=0.001, power=0.80, n_tests=1, dof=100)
    assert one.w == pytest.approx(3.290527, abs=2e-6)
    assert one.delta0 == pytest.approx(4.1321, abs=1e-4) and one.delta0 ** 2 == pytest.approx(17.07, abs=0.01)
    # Sidak: 50 tests at a family-wise alpha = 1 - 0.999^50 = 4.8794 % test each at 0.1 % exactly
    fam = critical_values(alpha=1 - 0.999 ** 50, power=0.80, n_tests=50, dof=100)
    assert fam.alpha_i == pytest.approx(0.001, rel=1e-9) and fam.w == pytest.approx(3.290527, abs=2e-6)
    # 146 tests at 5 %: alpha_i = 1 - 0.95^(1/146) = 3.51262e-4 (by hand: -expm1(ln 0.95 / 146)),
    # z(1 - alpha_i / 2) = 3.5742 (normal table, by bisection on erfc in the test below)
    ex = critical_values(alpha=0.05, power=0.80, n_tests=146, dof=98)
    assert ex.alpha_i == pytest.approx(3.51262e-4, rel=1e-5)
    from math import erfc, sqrt

    lo, hi = 3.0, 4.5
    for _ in range(80):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if erfc(mid / sqrt(2)) > ex.alpha_i else (lo, mid)
    assert ex.w == pytest.approx(lo, abs=1e-9) and ex.w == pytest.approx(3.5742, abs=1e-4)


def _dense_reference(net, res):
    """Independent dense least squares at the adjusted state: levelled stations R = Rz(theta), station
    datum (ST1 held), design matrix by central differences of Hz, V, D written out here."""
    st = res.state
    m, n = len(net.stations), len(net.point_names)
    theta0 = np.arctan2(st.R[:, 1, 0], st.R[:, 0, 0])
    x0 = np.concatenate([st.c[1:].ravel(), theta0[1:], st.points.ravel()])
    si, pj = net.shots.station, net.shots.point

    def f(x):
        c = np.vstack([st.c[:1], x[:3 * (m - 1)].reshape(-1, 3)])
        th = np.concatenate([theta0[:1], x[3 * (m - 1):4 * (m - 1)]])
        p = x[4 * (m - 1):].reshape(n, 3)
        d = p[pj] - c[si]
        ct, s = np.cos(th[si]), np.sin(th[si])
        u = np.stack([ct * d[:, 0] + s * d[:, 1], -s * d[:, 0] + ct * d[:, 1], d[:, 2]], axis=1)   # Rz^T d
        rho = np.hypot(u[:, 0], u[:, 1])
        return np.stack([np.arctan2(u[:, 1], u[:, 0]), np.arctan2(rho, u[:, 2]), np.linalg.norm(u, axis=1)], 1)

    l = net.shots.hvd
    v = f(x0) - l
    v[:, 0] = (v[:, 0] + np.pi) % (2 * np.pi) - np.pi
    A = np.zeros((3 * len(l), len(x0)))
    for k in range(len(x0)):
        h = 1e-4 if k < 3 * (m - 1) or k >= 4 * (m - 1) else 1e-9
        e = np.zeros(len(x0))
        e[k] = h
        dfk = (f(x0 + e) - f(x0 - e)) / (2 * h)
        dfk[:, 0] = (dfk[:, 0] * 2 * h + np.pi) % (2 * np.pi) - np.pi
        dfk[:, 0] /= 2 * h
        A[:, k] = dfk.ravel()
    Qll = np.zeros((3 * len(l), 3 * len(l)))
    for s in range(len(l)):
        Qll[3 * s:3 * s + 3, 3 * s:3 * s + 3] = net.shots.cov[s]
    P = np.linalg.inv(Qll)
    N = A.T @ P @ A
    Qvv = Qll - A @ np.linalg.solve(N, A.T)
    return v, A, P, Qvv


def test_redundancy_w_and_mdb_match_a_dense_textbook_solution():
    net, _ = simulate_network(4, 10, seed=31, tilt_rad=0.0)
    net = replace(net, datum=Datum("station", station="ST1"))
    res = adjust(net, Options(snoop=False))
    v, A, P, Qvv = _dense_reference(net, res)
    assert np.abs(A.T @ P @ v.ravel()).max() < 1e-6 * np.abs(A.T @ P).sum(axis=1).max()   # normal equations
    r = np.diag(Qvv @ P)
    PQP = P @ Qvv @ P
    w = (P @ v.ravel()) / np.sqrt(np.diag(PQP))
    mdb = res.critical.delta0 / np.sqrt(np.diag(PQP))
    assert r.sum() == pytest.approx(res.dof, abs=1e-6) and res.dof == 3 * len(v) - A.shape[1]
    ns = len(v)
    rows = res.rows
    for c in range(3):                  # engine rows: all Hz, then all V, then all D
        sl = slice(c * ns, (c + 1) * ns)
        assert np.allclose(rows["residual"][sl], v[:, c], rtol=1e-6, atol=1e-12)
        assert np.allclose(rows["redundancy"][sl], r[c::3], atol=1e-6)
        assert np.allclose(rows["w"][sl], w[c::3], atol=1e-5)
        assert np.allclose(rows["mdb"][sl], mdb[c::3], rtol=1e-5)
    # uncorrelated shots: the textbook forms w = v / (sigma sqrt(r)), MDB = delta0 sigma / sqrt(r)
    sig = np.sqrt(np.einsum("sii->si", net.shots.cov)).ravel()
    if np.allclose(net.shots.cov, np.einsum("sii,ij->sij", net.shots.cov, np.eye(3))):
        assert np.allclose(w, v.ravel() / (sig * np.sqrt(r)), atol=1e-5)
        assert np.allclose(mdb, res.critical.delta0 * sig / np.sqrt(r), rtol=1e-5)


def _gama(xml, out):
    import subprocess
    import xml.etree.ElementTree as ET

    r = subprocess.run(["gama-local", str(xml), "--xml", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    ns = "{http://www.gnu.org/software/gama/gama-local-adjustment}"
    adj = ET.parse(out).getroot().find(f"{ns}coordinates/{ns}adjusted")
    xyz = {p.find(f"{ns}id").text: np.array([float(e.text) * 1000 for e in p if e.tag != f"{ns}id"]) for p in adj}
    cm = ET.parse(out).getroot().find(f"{ns}coordinates/{ns}cov-mat")
    dim, band = int(cm.find(f"{ns}dim").text), int(cm.find(f"{ns}band").text)
    vals = iter(float(e.text) for e in cm.findall(f"{ns}flt"))
    C = np.zeros((dim, dim))
    for i in range(dim):
        for j in range(i, min(dim, i + band + 1)):
            C[i, j] = C[j, i] = next(vals)
    cov = {name: C[3 * k:3 * k + 3, 3 * k:3 * k + 3] for k, name in enumerate(xyz)}   # mm^2, listing order
    return xyz, cov


@pytest.mark.skipif(__import__("shutil").which("gama-local") is None, reason="gama-local is not on PATH")
def test_gnu_gama_agrees_on_covariances_and_from_perturbed_approximations(tmp_path, capsys):
    """gama-local gives the same inner-constraint covariance of every point; started 0.3 mm away from
    fieldcal's solution (non-datum points and stations) it finds the same coordinates."""
    import json
    import re
    from pathlib import Path

    from fieldcal.cli import main

    example = Path(__file__).resolve().parent.parent / "templates" / "network" / "network.yaml"
    xml = tmp_path / "net.xml"
    assert main(["export", "gama", str(example), "-o", str(xml)]) == 0
    capsys.readouterr()
    assert main(["adjust", str(example), "--json", "--no-snoop"]) == 0
    ours = json.loads(capsys.readouterr().out)
    _, cov = _gama(xml, tmp_path / "out.xml")
    for name, p in ours["points"].items():
        # gama prints 8 significant digits (mm^2); measured relative agreement 2e-8
        assert np.allclose(cov[name], p["cov"], rtol=1e-6, atol=1e-12), name
    rng = np.random.default_rng(3)

    def perturb(m):
        if 'adj="XYZ"' in m.group(0):
            return m.group(0)
        return re.sub(r'(\b[xyz])="([-0-9.]+)"',
                      lambda q: f'{q.group(1)}="{float(q.group(2)) + rng.uniform(-3e-4, 3e-4):.10f}"', m.group(0))

    xml.write_text(re.sub(r"<point [^>]*/>", perturb, xml.read_text()))
    xyz, _ = _gama(xml, tmp_path / "out2.xml")
    for name, v in xyz.items():
        mine = ours["points"][name]["xyz"] if name in ours["points"] else ours["stations"][name]["position"]
        # measured: within 3.6e-5 mm after gama's single linear step from 0.3 mm away
        assert np.abs(v - mine).max() < 2e-4, name


def _vstars_network(folder, sample, inflate=None, drop=None):
    """Station A: the real V-STARS bundle (its sX sY sZ); station B: the same points seen from a
    simulated tracker station (30 deg turned, 5 um noise) weighted by an instrument model."""
    rows = [r.split(",") for r in sample.read_text().splitlines() if r.strip()]
    lines = []
    for r in rows:
        if r[0] == drop:
            continue
        if r[0] == inflate:
            r = r[:4] + [f"{float(s) * 1000:.3f}" for s in r[4:7]] + r[7:]
        lines.append(",".join(r))
    (folder / "a.csv").write_text("\n".join(lines) + "\n")
    xyz = np.array([[float(v) for v in r[1:4]] for r in rows])
    th = np.radians(30.0)
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    u = (xyz - [2000.0, -1500.0, 300.0]) @ R + np.random.default_rng(1).normal(0, 0.005, xyz.shape)
    (folder / "b.csv").write_text("name,x,y,z\n" + "".join(f"{r[0]},{a:.5f},{b:.5f},{c:.5f}\n"
                                                           for r, (a, b, c) in zip(rows, u)))
    (folder / "network.yaml").write_text(
        "network: VSTARS\ninstrument: {sigma_hz_arcsec: 1, sigma_v_arcsec: 1, sigma_d_mm: 0.005}\n"
        "stations:\n  A: {exports: [a.csv], units: mm}\n  B: {exports: [b.csv], format: csv, units: mm}\n"
        "datum:\n  station: B\n")        # the frame of B, the same with and without A's shot
    return folder / "network.yaml", {r[0]: np.array([float(s) for s in r[4:7]]) for r in rows}


def test_vstars_sigmas_weight_the_shots_of_the_real_sample(shared_dir, tmp_path):
    from fieldcal.network.service import load_network
    from fieldcal.sim.network import cartesian_cov

    sample = shared_dir / "samples" / "vstars" / "Solat_M2_Set37_2024-08-24_Bundle4.csv"
    path, sig = _vstars_network(tmp_path, sample)
    net = load_network(str(path)).network
    a = net.shots.station == 0
    C = cartesian_cov(net.shots.hvd[a], net.shots.cov[a])
    S = np.array([sig[net.point_names[int(j)]] for j in net.shots.point[a]])
    assert a.sum() == len(sig) == 418
    assert np.allclose(C, np.einsum("ni,ij->nij", S ** 2, np.eye(3)), rtol=1e-9, atol=1e-15)
    # in the solution: a point whose V-STARS sigmas are made 1000x larger is adjusted as if station A
    # had not seen it at all, and its stated sigmas made it sharper than that
    name = "CODE1"
    full = adjust(net, Options(snoop=False))
    k = net.point_names.index(name)
    for folder, kw in (("inflated", {"inflate": name}), ("dropped", {"drop": name})):
        (tmp_path / folder).mkdir()
        p, _ = _vstars_network(tmp_path / folder, sample, **kw)
        n2 = load_network(str(p)).network
        res = adjust(n2, Options(snoop=False))
        j = n2.point_names.index(name)
        if folder == "inflated":
            inflated = np.diag(res.points_cov[j])
        else:
            dropped = np.diag(res.points_cov[j])
    assert np.allclose(inflated, dropped, rtol=1e-3)
    assert np.all(np.diag(full.points_cov[k]) < 0.9 * dropped)
    assert np.trace(full.points_cov[k]) < np.sum(sig[name] ** 2)      # sharper than A's own shot


def test_the_datum_defect_is_reported(tmp_path, capsys):
    import json

    from fieldcal.cli import main
    from fieldcal.sim.network import write_example

    write_example(tmp_path)
    path = tmp_path / "network.yaml"
    assert main(["adjust", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["datum"]["defect"] == 4          # levelled: 3 + 1
    path.write_text(path.read_text().replace("    levelled: true\n", ""))       # every station 6-DOF
    main(["adjust", str(path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert out["datum"]["defect"] == 6 and all(not s["levelled"] for s in out["stations"].values())


def test_mdb_effect_matches_a_re_adjustment_also_for_distance_coupled_points():
    """The MDB's effect on the shot's point: bias the observation by its MDB, adjust again, and
    measure how far the point moved (station datum, so both solutions share one frame)."""
    net, _ = simulate_network(4, 20, seed=17, distances=3)
    net = replace(net, datum=Datum("station", station="ST1"))
    res = adjust(net, Options(snoop=False))
    ns = len(net.shots)
    coupled = set(net.distances.i.tolist()) | set(net.distances.j.tolist())
    on_s = [s for s in range(ns) if net.shots.point[s] in coupled and net.shots.station[s] != 0]
    on_p = [s for s in range(ns) if net.shots.point[s] not in coupled and net.shots.station[s] != 0]
    assert on_s and on_p
    for s in (on_s[0], on_s[-1], on_p[0]):
        for c in range(3):
            row = c * ns + s
            eff, mdb = res.rows["mdb_effect_mm"][row], res.rows["mdb"][row]
            assert np.isfinite(eff) and eff > 0
            hvd = net.shots.hvd.copy()
            hvd[s, c] += mdb
            biased = adjust(replace(net, shots=replace(net.shots, hvd=hvd)), Options(snoop=False))
            j = int(net.shots.point[s])
            moved = np.linalg.norm(biased.points_xyz[j] - res.points_xyz[j])
            assert moved == pytest.approx(eff, rel=2e-3), (s, c)
