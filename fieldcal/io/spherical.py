"""Spherical tracker readings (Hz, V or El, D) to Cartesian x y z in the station frame.

Convention (docs/methods.md §2): with zenith angle ``V`` (0 = up) and a counter-clockwise ``Hz``
from +X seen from above::

    x = D sin V cos Hz,   y = D sin V sin Hz,   z = D cos V

An elevation ``El`` (0 = horizontal) is ``V = pi/2 - El``; a clockwise ``Hz`` is negated.
The angle unit and the Hz direction are properties of the export and are never guessed:
the profile or the flags must state them.
"""

from __future__ import annotations

import re

import numpy as np

from fieldcal.errors import InputError
from fieldcal.io.profiles import ImportOptions, angle_factor
from fieldcal.io.text import split_cells

ANGLES_HINT = "state the angle unit: --angles deg|gon|rad (or angles: in the import profile)"
VERTICAL_HINT = ("state it: --vertical zenith|elevation (or vertical: in the import profile), or name the "
                 "column Zenith or Elevation (El)")
# Header names that decide the vertical convention by themselves (docs/operator.md); 'V', 'VA'
# and 'Vertical angle' are used for both zenith angles and elevations, so they do not.
ZENITH_HEADERS = ("zenith", "zenith angle", "zen", "za")
ELEVATION_HEADERS = ("el", "elevation", "elev", "elevation angle")
# Zenith angles of points a tracker measures in a hall lie near 90 deg; all within 45 deg of the
# zenith (or, read as elevations, all steeper than 45 deg) suggests the other convention.
PLAUSIBLE_DEG = 45.0
HZ_HINT = "state the horizontal angle direction: --hz ccw|cw (counter-clockwise or clockwise seen from above)"


def to_xyz(hz, v, el, d_mm, opts: ImportOptions, context: str = "") -> np.ndarray:
    """Cartesian points from readings.

    hz   : (N,) horizontal angle in ``opts.angles``
    v    : (N,) zenith angle, or None
    el   : (N,) elevation angle, or None (exactly one of v, el)
    d_mm : (N,) distance, mm
    Returns (N, 3) float, mm.
    """
    if opts.angles is None:
        raise InputError("the angle unit of the spherical readings is not stated", context=context,
                         hint=ANGLES_HINT)
    if opts.hz is None:
        raise InputError("the horizontal angle direction is not stated", context=context, hint=HZ_HINT)
    k = angle_factor(opts.angles, context)
    hz_rad = np.asarray(hz, dtype=float) * k
    if opts.hz == "cw":
        hz_rad = -hz_rad
    if v is not None:
        vert = np.asarray(v, dtype=float) * k
        zenith = np.pi / 2 - vert if opts.vertical == "elevation" else vert
    else:
        vert = np.asarray(el, dtype=float) * k
        zenith = vert if opts.vertical == "zenith" else np.pi / 2 - vert
    d = np.asarray(d_mm, dtype=float)
    if (d < 0).any():
        raise InputError(f"negative distance in reading {int(np.flatnonzero(d < 0)[0]) + 1}", context=context)
    s = np.sin(zenith)
    return np.column_stack([d * s * np.cos(hz_rad), d * s * np.sin(hz_rad), d * np.cos(zenith)])


def from_xyz(xyz_mm, opts: ImportOptions) -> np.ndarray:
    """Inverse of :func:`to_xyz` (for tests and writers): (N, 3) Hz, V-or-El, D_mm."""
    xyz = np.asarray(xyz_mm, dtype=float).reshape(-1, 3)
    k = angle_factor(opts.angles or "rad")
    d = np.linalg.norm(xyz, axis=1)
    hz = np.arctan2(xyz[:, 1], xyz[:, 0])
    if opts.hz == "cw":
        hz = -hz
    zen = np.arctan2(np.hypot(xyz[:, 0], xyz[:, 1]), xyz[:, 2])  # well conditioned near the poles
    vert = np.pi / 2 - zen if opts.vertical == "elevation" else zen
    return np.column_stack([hz / k, vert / k, d])


def cylindrical_to_xyz(r_mm, theta_rad, z_mm) -> np.ndarray:
    """SpatialAnalyzer cylindrical (R, Theta ccw from +X, Z) to (N, 3) mm."""
    r = np.asarray(r_mm, dtype=float)
    t = np.asarray(theta_rad, dtype=float)
    return np.column_stack([r * np.cos(t), r * np.sin(t), np.asarray(z_mm, dtype=float)])


def vertical_convention(tf, layout, why: str, stated: str | None) -> tuple[str, str]:
    """The vertical-angle convention (zenith | elevation) and what decided it: the header name
    when it is unambiguous (Zenith, Elevation, El), else the profile or --vertical; a column map
    (--columns name,hz,v,d or ...,el,...) names it by its role. Never guessed."""
    role = "v" if "v" in layout.columns else "el"
    header = None
    if why.startswith("header row") and layout.start > 1:
        cells = split_cells(tf.line(layout.start - 1), layout.sep)
        i = layout.columns.index(role)
        if i < len(cells):
            header = cells[i].strip().strip('"').strip()
    decided = None
    if header is not None:
        name = re.sub(r"\s*[\(\[].*$", "", header).lower().replace("_", " ").strip()
        if name in ZENITH_HEADERS:
            decided = "zenith"
        elif name in ELEVATION_HEADERS:
            decided = "elevation"
    elif why == "column map":
        decided = "zenith" if role == "v" else "elevation"
        header = f"--columns {role}"
    if decided and stated and stated != decided:
        raise InputError(f"the column {header!r} holds {decided} angles but {stated} was stated", context=tf.path,
                         hint="drop --vertical (or vertical: in the profile): the header decides")
    if decided:
        return decided, f"column {header!r}"
    if stated:
        return stated, "as stated"
    what = f"the vertical angle column {header!r}" if header else "the vertical angle column"
    raise InputError(f"{what} does not say whether it holds zenith angles (0 = up) or elevations (0 = level)",
                     context=tf.path, hint=VERTICAL_HINT)


def implausible_vertical(xyz_mm, vertical: str) -> str | None:
    """A warning when no reading looks like the convention used: all zenith angles within
    PLAUSIBLE_DEG of the zenith (or nadir), i.e. all points steeply above or below the tracker."""
    xyz = np.asarray(xyz_mm, dtype=float).reshape(-1, 3)
    if len(xyz) < 3:
        return None
    zen = np.degrees(np.arctan2(np.hypot(xyz[:, 0], xyz[:, 1]), xyz[:, 2]))
    steep = (zen < PLAUSIBLE_DEG) | (zen > 180 - PLAUSIBLE_DEG)
    if not steep.all():
        return None
    if vertical == "zenith":
        return (f"all {len(xyz)} vertical angles read as zenith angles are within {PLAUSIBLE_DEG:g} deg of the "
                "vertical (points steeply above or below the tracker): were they elevations? (--vertical)")
    return (f"all {len(xyz)} vertical angles read as elevations are steeper than {PLAUSIBLE_DEG:g} deg: were "
            "they zenith angles? (--vertical)")
