"""fieldcal: laser-tracker accuracy fields, inside/outside consistency and multilateration."""

__version__ = "0.1.0"
