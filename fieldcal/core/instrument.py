"""Instrument models: the standard uncertainty of one tracker reading (docs/network.md).

A model states, as standard uncertainties (k = 1):

    sigma_Hz^2 = a_Hz^2 + (t / (D sin V))^2
    sigma_V^2  = a_V^2  + (t / D)^2
    sigma_D^2  = a_D^2  + (b_D D)^2

with a_Hz, a_V in rad, t the transverse (pointing and reflector centring) term in mm, a_D in
mm and b_D dimensionless (ppm / 1e6); the level reading has its own sigma per axis (rad).
Datasheets state maximum permissible errors (MPE); a shipped model divides them by the
coverage factor its source states and records that factor and the source.

Keys of a mapping (network.yaml ``instrument:``, campaign.yaml ``instrument:``):
``model`` (a shipped name), ``sigma_hz_arcsec``, ``sigma_v_arcsec``, ``sigma_transverse_mm``,
``sigma_d_mm``, ``sigma_d_ppm``, ``sigma_level_arcsec`` (each optional, 0 when absent; an
explicit key overrides the named model's term), ``serial`` (recorded, not used).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

import numpy as np

from fieldcal.errors import InputError

ARCSEC = np.pi / 648000.0

# key -> (field, factor from the key's unit to the field's unit)
_TERMS = {
    "sigma_hz_arcsec": ("sigma_hz_rad", ARCSEC),
    "sigma_v_arcsec": ("sigma_v_rad", ARCSEC),
    "sigma_transverse_mm": ("sigma_transverse_mm", 1.0),
    "sigma_d_mm": ("sigma_d_mm", 1.0),
    "sigma_d_ppm": ("sigma_d_ppm", 1.0),
    "sigma_level_arcsec": ("sigma_level_rad", ARCSEC),
}
SIGMA_KEYS = tuple(_TERMS)  # the keys of the standard uncertainties, in their units
_OTHER_KEYS = ("model", "serial")


@dataclass(frozen=True)
class InstrumentModel:
    """Standard uncertainties of one tracker's readings (lengths mm, angles rad)."""

    name: str | None
    sigma_hz_rad: float = 0.0
    sigma_v_rad: float = 0.0
    sigma_transverse_mm: float = 0.0
    sigma_d_mm: float = 0.0
    sigma_d_ppm: float = 0.0
    sigma_level_rad: float = 0.0
    source: str | None = None
    coverage_k: float | None = None
    serial: str | None = None

    stated = True            # an uncertainty is stated (see UnknownInstrument)

    def sigmas(self, d_mm, v_rad):
        """(sigma_hz_rad, sigma_v_rad, sigma_d_mm) arrays for distances d_mm and zenith angles v_rad."""
        d = np.asarray(d_mm, dtype=float)
        v = np.asarray(v_rad, dtype=float)
        t = self.sigma_transverse_mm
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = d * np.abs(np.sin(v))
            hz_t = np.where(rho > 0, t / np.where(rho > 0, rho, 1.0), np.inf if t > 0 else 0.0)
            v_t = np.where(d > 0, t / np.where(d > 0, d, 1.0), np.inf if t > 0 else 0.0)
        s_hz = np.sqrt(self.sigma_hz_rad ** 2 + hz_t ** 2)
        s_v = np.sqrt(self.sigma_v_rad ** 2 + v_t ** 2)
        s_d = np.sqrt(self.sigma_d_mm ** 2 + (self.sigma_d_ppm * 1e-6 * d) ** 2)
        return s_hz, s_v, s_d

    def is_zero(self) -> bool:
        """True when no angle or no distance term is stated (no weights can be formed)."""
        ang = self.sigma_hz_rad > 0 or self.sigma_transverse_mm > 0
        ver = self.sigma_v_rad > 0 or self.sigma_transverse_mm > 0
        dist = self.sigma_d_mm > 0 or self.sigma_d_ppm > 0
        return not (ang and ver and dist)

    def as_dict(self) -> dict:
        """The model in the mapping's keys and units (arcsec, mm, ppm)."""
        out = {"model": self.name}
        for key, (field, f) in _TERMS.items():
            out[key] = getattr(self, field) / f
        out["source"] = self.source
        out["coverage_k"] = self.coverage_k
        return out

    @classmethod
    def from_mapping(cls, mapping, where: str):
        """An InstrumentModel, or an UnknownInstrument for a model name that is not shipped and
        states no sigma key (campaign.yaml files say ``model: Leica AT901``)."""
        return _from_mapping(mapping, where, None)

    def overridden(self, mapping, where: str) -> InstrumentModel:
        """This model with a station's override applied (a new ``model`` replaces it first)."""
        out = _from_mapping(mapping, where, self)
        if not out.stated:
            raise InputError(f"unknown instrument model {out.name!r} in a station override",
                             context=where, hint=_shipped_hint())
        return out


@dataclass(frozen=True)
class UnknownInstrument:
    """A model name that fieldcal does not ship, with no sigma stated: no uncertainty known."""

    name: str | None
    serial: str | None = None

    stated = False

    def sigmas(self, d_mm, v_rad):
        raise InputError(f"no uncertainty is stated for instrument {self.name!r}",
                         hint="give the sigma_* keys or a shipped model: " + _shipped_hint())

    def overridden(self, mapping, where: str) -> InstrumentModel:
        out = _from_mapping(mapping, where, None)
        if not out.stated:
            raise InputError(f"unknown instrument model {out.name!r}", context=where, hint=_shipped_hint())
        return out


def is_unknown(model) -> bool:
    """True for a campaign whose instrument states no known model and no sigma."""
    return model is None or not getattr(model, "stated", False)


def normalise(name: str) -> str:
    """Case- and punctuation-insensitive key of a model name ("Leica AT-500" -> "leicaat500")."""
    return re.sub(r"[^a-z0-9]", "", str(name).lower())


def _shipped_hint() -> str:
    return "shipped models: " + ", ".join(sorted(SHIPPED_MODELS)) + " (or state the sigma_* keys)"


def find_model(name: str) -> InstrumentModel | None:
    """The shipped model whose name matches (case and punctuation ignored), else None."""
    key = normalise(name)
    for shipped, model in SHIPPED_MODELS.items():
        if normalise(shipped) == key:
            return model
    return None


def _number(value, key: str, where: str) -> float:
    if isinstance(value, bool):
        value = None
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = float("nan")
    if not np.isfinite(x) or x < 0:
        raise InputError(f"instrument key {key!r} must be a number >= 0, got {value!r}", context=where)
    return x


def _from_mapping(mapping, where: str, base: InstrumentModel | None):
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, dict):
        raise InputError("instrument must be a mapping of model and sigma_* keys", context=where,
                         hint=_shipped_hint())
    for key in mapping:
        if key not in _TERMS and key not in _OTHER_KEYS:
            raise InputError(f"unknown instrument key {key!r}", context=where,
                             hint="keys: " + ", ".join(_OTHER_KEYS + tuple(_TERMS)) + "; " + _shipped_hint())
    serial = mapping.get("serial")
    serial = None if serial is None else str(serial)
    terms = {k: _number(v, k, where) for k, v in mapping.items() if k in _TERMS}
    name = mapping.get("model")
    model = base
    if name is not None:
        model = find_model(str(name))
        if model is None:
            if not terms:
                return UnknownInstrument(str(name), serial or (base.serial if base else None))
            # a user's own model: its name plus the stated terms
            model = InstrumentModel(name=str(name), source="user-defined")
    if model is None:
        model = InstrumentModel(name=None, source="user-defined" if terms else None)
    fields = {_TERMS[k][0]: v * _TERMS[k][1] for k, v in terms.items()}
    if serial is not None:
        fields["serial"] = serial
    return replace(model, **fields) if fields else model


def _mpe_model(name, *, adm_um, adm_um_per_m, r0_um, t_um, t_um_per_m, k, source, level_arcsec=0.0):
    """A model from ISO 10360-10 subsystem MPEs: ADM e_ADM = adm_um + adm_um_per_m * L,
    R0 offset e_R0, transverse e_T = t_um + t_um_per_m * L, each divided by k.

    The fixed ADM and R0 parts are combined in quadrature into sigma_d_mm; the length-
    proportional transverse part is an angle (um/m = urad) on both axes; the fixed transverse
    part is t (pointing and centring).
    """
    return InstrumentModel(
        name=name,
        sigma_hz_rad=t_um_per_m * 1e-6 / k,
        sigma_v_rad=t_um_per_m * 1e-6 / k,
        sigma_transverse_mm=t_um * 1e-3 / k,
        sigma_d_mm=float(np.hypot(adm_um, r0_um)) * 1e-3 / k,
        sigma_d_ppm=adm_um_per_m / k,
        sigma_level_rad=level_arcsec * ARCSEC,
        source=source,
        coverage_k=k,
    )


# Only models whose public datasheet or manual was found are shipped (docs/network.md lists
# what was searched and not found).
SHIPPED_MODELS: dict[str, InstrumentModel] = {
    "leica-at500": _mpe_model(
        "leica-at500", adm_um=10.0, adm_um_per_m=0.3, r0_um=5.0, t_um=15.0, t_um_per_m=6.0, k=2.0,
        source=("Leica Absolute Tracker AT500 User Manual, sec. 2.8 (ISO 10360-10:2021 Annex D "
                "subsystem MPEs: e_ADM 10 um + 0.3 um/m, e_R0 5 um, e_T 15 um + 6 um/m; "
                "'typical results are half of the MPE' -> k = 2), "
                "https://www.manualslib.com/manual/2861259/Leica-At500.html?page=39"),
    ),
}
