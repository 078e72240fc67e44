"""Length units at the edges: Vantage works in metres inside (REP-103) and converts on input."""

from __future__ import annotations

from typing import Literal

from common.errors import UnitsError

__all__ = ["LENGTH_UNITS", "LengthUnit", "to_metres"]

LengthUnit = Literal["mm", "cm", "m", "in"]

#: Metres per unit.
LENGTH_UNITS: dict[str, float] = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}


def to_metres(unit: str) -> float:
    """Return the scale that turns lengths in ``unit`` into metres."""
    try:
        return LENGTH_UNITS[unit]
    except KeyError:
        known = ", ".join(LENGTH_UNITS)
        raise UnitsError(f"unknown length unit {unit!r}: use one of {known}") from None
