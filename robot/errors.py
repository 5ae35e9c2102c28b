"""Typed errors raised at the library's boundary, and the checks that raise them.

Every check names the parameter, its valid range with units and the value it got, so that
the CLI can print it as is and the GUI can show it beside the widget.
"""

from __future__ import annotations

import math
import numbers

import numpy as np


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
    """Return ``float(value)`` or raise :class:`InvalidParameter` naming ``name`` and its range.

    Args:
        name: Parameter name as the user knows it (field, CLI flag or slider).
        value: The value to check; a real number (``bool`` and strings are refused: a
            string that looks like a number is the caller's to parse).
        lo, hi: Closed bounds (``lo`` open when ``lo_open``).
        lo_open: Exclude ``lo`` itself (a gain that must be strictly positive).
        unit: Unit printed after the range.
    """
    left = "(" if lo_open else "["
    rng = f"{left}{lo:g}, {hi:g}]{(' ' + unit) if unit else ''}"
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "fiu":
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidParameter(f"{name} must be a number in {rng}, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise InvalidParameter(f"{name} must be finite and in {rng}, got {x}")
    if x < lo or x > hi or (lo_open and x == lo):
        raise InvalidParameter(f"{name} must be in {rng}, got {x:g}")
    return x


def check_point(name: str, value: object, bound: float = 100.0) -> tuple[float, float, float]:
    """Return a 3-D point as a tuple of floats or raise :class:`InvalidParameter`.

    Args:
        name: Parameter name.
        value: Three finite coordinates [m].
        bound: Largest absolute coordinate accepted [m].
    """
    try:
        p = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be 3 coordinates in [-{bound:g}, {bound:g}] m, got {value!r}") from None
    if p.shape != (3,):
        raise InvalidParameter(f"{name} must be 3 coordinates in [-{bound:g}, {bound:g}] m, got shape {p.shape}")
    if not np.isfinite(p).all() or (np.abs(p) > bound).any():
        raise InvalidParameter(
            f"{name} must be finite and in [-{bound:g}, {bound:g}] m per axis, got {tuple(p.tolist())}"
        )
    return (float(p[0]), float(p[1]), float(p[2]))
