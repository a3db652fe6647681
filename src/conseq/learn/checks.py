"""Range checks written beside the config fields they guard.

A field declares its range in its metadata, ``field(default=..., metadata=at_least(1))``, and
:func:`problems` reads them all, so a field's type (checked by conseq.run.config against the
annotation) and its range live in one line of its dataclass.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from typing import Any


def check(predicate: Callable[[Any], bool], expectation: str) -> dict:
    """Field metadata: the value must satisfy ``predicate``; ``expectation`` says so in words
    ('must be positive')."""
    return {"check": (predicate, expectation)}


def positive() -> dict:
    return check(lambda v: v > 0, "must be positive")


def non_negative() -> dict:
    return check(lambda v: v >= 0, "must not be negative")


def at_least(low: float) -> dict:
    return check(lambda v: v >= low, f"must be at least {low}")


def within(low: float, high: float, low_open: bool = False, high_open: bool = False) -> dict:
    """In the interval from ``low`` to ``high``, each end closed unless said open."""
    text = f"{'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    return check(
        lambda v: (v > low if low_open else v >= low) and (v < high if high_open else v <= high),
        f"must be in {text}",
    )


def problems(config: Any, prefix: str = "") -> Iterator[str]:
    """A message ('sac.lr must be positive, got -1.0') for each field of the dataclass instance
    ``config``, and of the dataclasses it holds, whose value breaks its declared range."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            yield from problems(value, f"{prefix}{f.name}.")
        elif "check" in f.metadata:
            predicate, expectation = f.metadata["check"]
            if not predicate(value):
                shown = list(value) if isinstance(value, tuple) else value
                yield f"{prefix}{f.name} {expectation}, got {shown}"
