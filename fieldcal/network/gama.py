"""``fieldcal export gama``: a levelled network as GNU Gama gama-local XML (docs/network.md).

Conventions (also written into the file's <description>): axes-xy="en" and
angles="right-handed", i.e. x east, y north, z up and counter-clockwise directions, which is
fieldcal's network frame and its Hz direction; Hz is a <direction> in its station's <obs>
set (one orientation unknown per set), V a <z-angle> (zenith), D an <s-distance>;
coordinates and distances in metres, angles in gon, angle sigmas in cc (1e-4 gon) and
distance sigmas in mm. The approximate coordinates are fieldcal's adjusted ones, so gama
needs one iteration. gama-local has no tilt unknowns: 6-DOF stations and stations levelled
from a tilt reading are refused. Correlated shot covariances are written as their
standard deviations (gama-local reads them per observation).
"""

from __future__ import annotations

from xml.sax.saxutils import escape, quoteattr

import numpy as np

from fieldcal.core.network import LEVELLED, Options, adjust
from fieldcal.errors import InputError
from fieldcal.fileio import atomic_write
from fieldcal.network.service import load_network

GON = 200.0 / np.pi
CC = GON * 1e4


def gama_xml(net, xyz_mm: np.ndarray, c_mm: np.ndarray, where: str = "") -> str:
    """The XML text of a levelled network with approximate coordinates xyz_mm (points), c_mm (stations)."""
    for s in net.stations:
        if s.kind != LEVELLED:
            raise InputError(f"station {s.name} is not levelled ({s.kind}): gama-local has no tilt unknowns",
                             context=where, hint="export gama takes levelled: true stations only")
        if s.up_station is not None and abs(float(s.up_station[2]) - 1.0) > 1e-15:
            raise InputError(f"station {s.name} is levelled from a tilt reading: gama-local needs levelled stations",
                             context=where, hint="export gama takes levelled: true stations only")
        if s.range_scale:
            raise InputError(f"station {s.name} estimates a range scale: gama-local has no such unknown",
                             context=where)
    d = net.datum
    if d.kind not in ("free", "fixed"):
        raise InputError(f"datum {d.kind!r} cannot be written for gama-local here", context=where,
                         hint="use datum: free: [...] or fixed: nominals.csv for the export")
    names = set(net.point_names) | {s.name for s in net.stations}
    if len(names) != len(net.point_names) + len(net.stations):
        raise InputError("a station has the name of a point: gama-local needs distinct ids", context=where)
    K = set(net.point_names if d.points is None else d.points) if d.kind == "free" else set()
    fixed = set(d.nominal) if d.kind == "fixed" else set()
    corr = bool(np.any(np.abs(net.shots.cov - np.einsum("nii->ni", net.shots.cov)[:, :, None] * np.eye(3)) > 0))
    out = ['<?xml version="1.0" ?>',
           '<gama-local xmlns="http://www.gnu.org/software/gama/gama-local">',
           '<network axes-xy="en" angles="right-handed">',
           "<description>" + escape(
               f"fieldcal network {net.name}: levelled tracker stations. Axes x east, y north, z up "
               "(fieldcal's network frame, mm there, metres here); directions counter-clockwise from each "
               "station's x axis (fieldcal Hz) with one orientation unknown per obs set; z-angle = zenith "
               "angle V; s-distance = slope distance D; angles in gon, angle sigmas in cc, distance sigmas in "
               "mm. Datum: " + (f"free, inner constraints over {len(K)} points (adj XYZ)" if K else
                                f"fixed, {len(fixed)} points") + ". Approximations: fieldcal's adjusted "
               "coordinates." + (" Correlated shot covariances are written as standard deviations only."
                                 if corr else "")) + "</description>",
           '<parameters sigma-apr="1.0" conf-pr="0.95" tol-abs="1000" sigma-act="apriori" />',
           "<points-observations>"]
    for j, n in enumerate(net.point_names):
        x, y, z = xyz_mm[j] / 1000.0
        tag = 'fix="xyz"' if n in fixed else ('adj="XYZ"' if n in K else 'adj="xyz"')
        out.append(f'<point id={quoteattr(n)} x="{x:.10f}" y="{y:.10f}" z="{z:.10f}" {tag} />')
    for i, s in enumerate(net.stations):
        x, y, z = c_mm[i] / 1000.0
        out.append(f'<point id={quoteattr(s.name)} x="{x:.10f}" y="{y:.10f}" z="{z:.10f}" adj="xyz" />')
    sh = net.shots
    for i, s in enumerate(net.stations):
        sel = np.flatnonzero(sh.station == i)
        out.append(f"<obs from={quoteattr(s.name)}>")
        for k in sel:
            to = quoteattr(net.point_names[int(sh.point[k])])
            hz, v, dd = sh.hvd[k]
            sd = np.sqrt(np.diag(sh.cov[k]))
            out.append(f'  <direction to={to} val="{(hz * GON) % 400.0:.12f}" stdev="{sd[0] * CC:.12g}" />')
            out.append(f'  <z-angle to={to} val="{v * GON:.12f}" stdev="{sd[1] * CC:.12g}" />')
            out.append(f'  <s-distance to={to} val="{dd / 1000.0:.10f}" stdev="{sd[2]:.12g}" />')
        out.append("</obs>")
    dist = net.distances
    for k in range(len(dist)):
        a, b = net.point_names[int(dist.i[k])], net.point_names[int(dist.j[k])]
        out.append(f"<obs from={quoteattr(a)}>")
        out.append(f'  <s-distance to={quoteattr(b)} val="{dist.d_mm[k] / 1000.0:.10f}" '
                   f'stdev="{dist.sigma_mm[k]:.12g}" />')
        out.append("</obs>")
    out += ["</points-observations>", "</network>", "</gama-local>", ""]
    return "\n".join(out)


def export_gama(path: str, output: str) -> str:
    loaded = load_network(path)
    net = loaded.network
    gama_xml(net, np.zeros((len(net.point_names), 3)), np.zeros((len(net.stations), 3)), path)   # refuse early
    res = adjust(net, Options(snoop=False))
    text = gama_xml(net, res.points_xyz, res.state.c, path)
    try:
        atomic_write(output, text.encode("utf-8"))
    except OSError as exc:
        raise InputError(f"cannot write {output}: {exc.strerror or exc}", context=str(output)) from None
    n_obs = 3 * len(net.shots) + len(net.distances)
    return (f"wrote {output}: gama-local XML, {len(net.stations)} levelled stations, {len(net.point_names)} points, "
            f"{n_obs} observations (datum {net.datum.kind}); check it with: gama-local {output} --xml result.xml")
