"""The report template a site brands its reports with (templates/report-template.yaml).

    company: ACME Metrology
    title: Laser-tracker accuracy field report
    logo: acme-logo.png          # relative to the template file; null for none
    cover_fields: {Customer: Shipyard X, Order / job number: "4711"}
    footer: Accredited to ISO/IEC 17025

Every value is rendered as text; unknown keys are refused with the file and line.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from fieldcal import yamlfile
from fieldcal.errors import InputError, RecipeError
from fieldcal.resources import shipped

KEYS = ("company", "title", "logo", "cover_fields", "footer")
DEFAULT_TITLE = "Laser-tracker accuracy field report"


@dataclass(frozen=True)
class Branding:
    company: str = ""
    title: str = DEFAULT_TITLE
    logo: Path | None = None
    cover_fields: list[tuple[str, str]] = field(default_factory=list)
    footer: str = ""
    source: str = "built-in"


def _text(v, where: str, key: str) -> str:
    if v is None:
        return ""
    if isinstance(v, (dict, list)):
        raise InputError(f"'{key}' must be a text, got a {type(v).__name__}", context=where)
    return str(v)


def load_branding(path=None) -> Branding:
    """The branding of ``path``, or of the shipped template when ``path`` is None."""

    p = Path(path) if path is not None else shipped("templates", "report-template.yaml")
    try:
        data, lines = yamlfile.load(p)
    except RecipeError as exc:
        raise InputError(exc.message, context=exc.context, hint="a report template is YAML") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError("a report template must be a mapping (company, title, logo, "
                         "cover_fields, footer)", context=f"{p}:1")

    def where(*key) -> str:
        line = yamlfile.line_of(lines, key)
        return f"{p}:{line}" if line else str(p)

    for k in data:
        if k not in KEYS:
            raise InputError(f"unknown key {k!r} (expected one of {', '.join(KEYS)})",
                             context=where(k))
    cover = data.get("cover_fields") or {}
    if not isinstance(cover, dict):
        raise InputError("'cover_fields' must be a mapping of label: value",
                         context=where("cover_fields"))
    logo = data.get("logo")
    logo_path = None
    if logo not in (None, ""):
        logo_path = (p.parent / str(logo)).resolve()
        if not logo_path.is_file():
            raise InputError(f"logo {logo!r} not found (looked at {logo_path})", context=where("logo"))
    return Branding(
        company=_text(data.get("company"), where("company"), "company"),
        title=_text(data.get("title"), where("title"), "title") or DEFAULT_TITLE,
        logo=logo_path,
        cover_fields=[(str(k), _text(v, where("cover_fields", k), str(k))) for k, v in cover.items()],
        footer=_text(data.get("footer"), where("footer"), "footer"),
        source=str(p),
    )
