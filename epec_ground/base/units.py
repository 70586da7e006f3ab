"""Numbers as people read them (SPEC §1: millimetres, pixels and degrees in what people
read; metres and radians in machine files): one place for the unit and the precision of
every value a message, a review or a report prints."""

from __future__ import annotations

import math

#: The SI unit of each display unit, for machine files (``--json`` ``unit`` fields).
SI_OF_DISPLAY = {"mm": "m", "deg": "rad", "px": "px"}


def _finite(value) -> float | None:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def mm(value_m, digits: int | None = 2) -> str:
    """``0.0144682`` -> ``"14.47 mm"``; ``digits=None``: the shortest form (``"2 mm"``);
    ``"—"`` when there is no finite value."""
    value = _finite(value_m)
    if value is None:
        return "—"
    return f"{value * 1e3:g} mm" if digits is None else f"{value * 1e3:.{digits}f} mm"


def px(value_px, digits: int = 2) -> str:
    """``7.4213`` -> ``"7.42 px"``."""
    value = _finite(value_px)
    return "—" if value is None else f"{value:.{digits}f} px"


def deg(value_rad, digits: int = 2) -> str:
    """``0.5`` (rad) -> ``"28.65°"``."""
    value = _finite(value_rad)
    return "—" if value is None else f"{math.degrees(value):.{digits}f}°"
