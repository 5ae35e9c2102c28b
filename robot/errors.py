"""Typed errors raised at the library's boundary."""

from __future__ import annotations

import math


class InvalidParameter(ValueError):
    """A parameter is NaN, infinite or outside its valid range; the message names it."""


class SimulationDiverged(RuntimeError):
    """The closed loop left its bounds (non-finite state, runaway error or speed)."""


def check_range(
    name: str,
    value: float,
    lo: float,
    hi: float,
    *,
    lo_open: bool = False,
    unit: str = "",
) -> float:
    """Return ``float(value)`` or raise :class:`InvalidParameter` naming ``name`` and its range."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be a number, got {value!r}") from None
    left = "(" if lo_open else "["
    rng = f"{left}{lo:g}, {hi:g}]{(' ' + unit) if unit else ''}"
    if not math.isfinite(x):
        raise InvalidParameter(f"{name} must be finite and in {rng}, got {x}")
    if x < lo or x > hi or (lo_open and x == lo):
        raise InvalidParameter(f"{name} must be in {rng}, got {x:g}")
    return x
