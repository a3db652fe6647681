"""Checks of backend options: a bad value is a ValueError that names the option."""

from __future__ import annotations


def check_number(name: str, value: object, low: float, high: float, integer: bool = False) -> float:
    """``value`` as a float (int if ``integer``) in [low, high], else ValueError naming it."""
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or not low <= value <= high:
        kind = "an integer" if integer else "a number"
        raise ValueError(f"{name} must be {kind} in [{low:g}, {high:g}], got {value!r}")
    return int(value) if integer else float(value)
