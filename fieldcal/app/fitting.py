"""Library entry for the ad-hoc fit: read two point tables, match by name, best-fit."""

from __future__ import annotations

from dataclasses import dataclass

from fieldcal.core.bestfit import FitResult, fit
from fieldcal.core.conditioning import of_fit
from fieldcal.core.tolerance import Tolerance
from fieldcal.errors import GeometryError, InputError
from fieldcal.io.pointtable import load_point_table
from fieldcal.points import match

MAX_COORD_MM = 1e9  # 1000 km: larger coordinates are a unit or column mistake, not a structure


@dataclass(frozen=True)
class PointTableFit:
    nominals_path: str
    measured_path: str
    fit: FitResult
    only_nominal: tuple[str, ...]
    only_measured: tuple[str, ...]
    conditioning: object = None   # fieldcal.core.conditioning.Conditioning

    @property
    def warnings(self) -> list[str]:
        c = self.conditioning
        if c is not None and c.warns(self.fit.tolerance.max_mm):
            return [c.text() + (f" (max tolerance {self.fit.tolerance.max_mm:g} mm)"
                                if self.fit.tolerance.max_mm else "")]
        return []

    @property
    def outcome(self) -> str:
        """The fit's outcome, at least warn when its geometry leaves the targets ill-determined."""
        return "warn" if self.fit.outcome == "pass" and self.warnings else self.fit.outcome

    def to_json(self) -> dict:
        fr = self.fit
        return {
            "rotation": fr.transform.R.tolist(),
            "translation": fr.transform.t.tolist(),
            "scale": fr.transform.scale,
            "rms": fr.rms,
            "max": fr.max_abs,
            "dof": fr.dof,
            "outcome": self.outcome,
            "residuals": {
                r["point"]: {k: r[k] for k in ("dx", "dy", "dz", "d", "used")} for r in fr.residual_table()
            },
            "n_points": fr.n_points,
            "free": list(fr.free),
            "up": list(fr.up) if fr.up else None,
            "rule": fr.tolerance.rule(),
            "units": "mm",
            "frame": {"from": "measured (station)", "to": "nominals"},
            "unmatched": {"nominals": list(self.only_nominal), "measured": list(self.only_measured)},
            "redundancy": fr.dof,
            "conditioning": None if self.conditioning is None else {
                "condition": self.conditioning.condition, "sigma_mm": self.conditioning.sigma_mm,
                "worst_point": self.conditioning.worst_point, "predicted_mm": self.conditioning.predicted_mm},
            "warnings": self.warnings,
        }


def fit_point_tables(nominals_path, measured_path, *, free, up=None, exclude=(), rms_tol=None, max_tol=None,
                     read=None):
    """Best fit of two point tables. ``read``: import options for both files (fmt, units,
    round, station ...), passed to :func:`fieldcal.io.pointtable.load_point_table`."""

    read = dict(read or {})
    for name, tol in (("--rms-tol", rms_tol), ("--max-tol", max_tol)):
        if tol is not None and not tol > 0:
            raise InputError(f"{name} must be a positive length in mm, got {tol:g}")
    if not free:
        raise InputError("--dof names no free parameter", hint="e.g. --dof tx,ty,tz,rx,ry,rz")
    nominal = load_point_table(nominals_path, **{k: v for k, v in read.items() if k != "round"})
    measured = load_point_table(measured_path, **read)
    for label, ps in (("nominals", nominal), ("measured", measured)):
        big = [n for n, p in zip(ps.names, ps.xyz) if abs(p).max() > MAX_COORD_MM]
        if big:
            raise InputError(f"{label}: coordinates beyond {MAX_COORD_MM:g} mm for {', '.join(big[:5])}",
                             context=str(ps.source), hint="check the units (--units) and the columns")
    common, only_meas, only_nom = match(measured, nominal)
    if len(common) < 3:
        raise GeometryError(
            f"{len(common)} point name(s) in common between {measured_path} and {nominals_path}"
            f" ({', '.join(common) or 'none'}): a best fit needs at least 3",
            hint=f"names only in measured: {', '.join(only_meas) or '-'}; "
                 f"only in nominals: {', '.join(only_nom) or '-'}",
        )
    result = fit(
        common,
        measured.subset(common).xyz,
        nominal.subset(common).xyz,
        free=free,
        up=up,
        exclude=exclude,
        tolerance=Tolerance(rms_tol, max_tol),
    )

    # the points that use the fit: the measured ones not fitted (excluded, or without a nominal)
    targets = [n for n in common if n in set(exclude)] + list(only_meas)
    cond = of_fit(result, nominal.subset(common).xyz, targets,
                  measured.subset(targets).xyz if targets else [])
    return PointTableFit(str(nominals_path), str(measured_path), result, tuple(only_nom), tuple(only_meas), cond)
