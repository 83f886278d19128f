"""Length units of the input, and warnings when an object's size or mass says they are wrong."""

from __future__ import annotations

import math

from polysim.errors import PolysimError

#: Metres per unit, for ``--units``.
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}

#: Plausible range of a simulated object's bounding-box diagonal (m) and its mass limit (kg).
MIN_SIZE, MAX_SIZE, MAX_MASS = 0.001, 20.0, 10_000.0
_TYPICAL_SIZE = 0.3  # m: the size the unit guess aims for


def metres_per_unit(units: str = "m", scale: float = 1.0) -> float:
    """Metres per input unit: the unit's length times an extra ``scale`` factor."""
    if units not in UNITS:
        raise PolysimError(f"--units: unknown unit {units!r} (choose from {', '.join(UNITS)})")
    if not (math.isfinite(scale) and scale > 0):
        raise PolysimError(f"--scale must be a positive finite number, got {scale!r}")
    return UNITS[units] * scale


def likely_unit(diagonal_in_units: float) -> str:
    """The unit that makes an object of this diagonal (in input units) closest to a typical size."""
    return min(UNITS, key=lambda u: abs(math.log(max(diagonal_in_units * UNITS[u], 1e-300) / _TYPICAL_SIZE)))


def scale_warnings(diagonal_m: float, mass_kg: float, scale: float) -> list[str]:
    """One line per implausible size or mass of an object already scaled to metres, naming the
    unit the input was probably in."""
    guess = likely_unit(diagonal_m / scale)
    hint = f"was the input in {guess}? pass --units {guess}" if UNITS[guess] != scale else "check --units/--scale"
    lines = []
    if diagonal_m > MAX_SIZE:
        lines.append(f"the object is {diagonal_m:.4g} m across (over {MAX_SIZE:g} m); {hint}")
    elif diagonal_m < MIN_SIZE:
        lines.append(f"the object is {diagonal_m * 1000:.4g} mm across (under {MIN_SIZE * 1000:g} mm); {hint}")
    if mass_kg > MAX_MASS:
        lines.append(f"the object weighs {mass_kg / 1000:.4g} t (over {MAX_MASS / 1000:g} t); {hint}")
    return lines
