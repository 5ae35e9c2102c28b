"""The study's methods: every objective of :data:`robot.objectives.METHODS`, with fixed parameters.

Nothing is tuned per scene. Each method's parameters come from the parameter table
(:mod:`robot.params`) and are written into the study's output:

* the escape velocity of Eq. (18) twice: ``ev-lambda-1`` at the paper's reading (v_m = 20 m/s,
  lambda = 1 m, the table's defaults) and ``ev-lambda-0.1`` at the short length scale the
  moving-obstacle and feeding experiments run beside it (:data:`SHORT_LAMBDA`, same v_m);
* every baseline with a gain k (reciprocal, min-distance, squared-distance) at the server's and
  bench's rule, :func:`robot.matching.equal_escape_speed_gain`: it asks for the paper's escape
  velocity's speed at the table's ``match_distance`` (0.1 m), whatever the scene;
* any other method of ``METHODS`` (the barrier QP, once it is there) at its table defaults.

The list is built from ``METHODS``, so a method added there joins the study by itself.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from app.experiments.specs import PAPER_LAMBDA, PAPER_V_M
from robot.errors import InvalidParameter
from robot.matching import equal_escape_speed_gain
from robot.objectives import METHODS, EscapeVelocity, Objective, make_objective
from robot.params import default

SHORT_LAMBDA = 0.1
"""The short length scale of the escape velocity [m] (the moving-obstacle and feeding presets' second lambda)."""


@dataclass(frozen=True)
class StudyMethod:
    """One method of the study: its label in the tables and the objective's parameters."""

    label: str
    """Name in the runs table (``ev-lambda-1``, ``reciprocal``, ...)."""
    method: str
    """Key of :data:`robot.objectives.METHODS`."""
    kwargs: tuple[tuple[str, float], ...]
    """Keyword arguments of the objective (fixed for the whole study)."""

    def objective(self) -> Objective:
        """The objective, built anew (cheap; objectives are frozen)."""
        return make_objective(self.method, **dict(self.kwargs))


def _fields(method: str) -> set[str]:
    return {f.name for f in fields(METHODS[method])}


def study_methods() -> tuple[StudyMethod, ...]:
    """Every method of the module docstring, in ``METHODS`` order (the escape velocity's two first)."""
    ev = EscapeVelocity(v_m=PAPER_V_M, length_scale=PAPER_LAMBDA)
    match = default("match_distance")
    out: list[StudyMethod] = []
    for name in METHODS:
        if name == EscapeVelocity.name:
            for lam in (PAPER_LAMBDA, SHORT_LAMBDA):
                out.append(StudyMethod(f"ev-lambda-{lam:g}", name, (("v_m", PAPER_V_M), ("length_scale", lam))))
        elif "gain" in _fields(name):
            out.append(StudyMethod(name, name, (("gain", equal_escape_speed_gain(name, ev, match)),)))
        else:
            out.append(StudyMethod(name, name, ()))
    return tuple(out)


def labels() -> tuple[str, ...]:
    """Labels of :func:`study_methods`."""
    return tuple(m.label for m in study_methods())


def select(names: tuple[str, ...] | None) -> tuple[StudyMethod, ...]:
    """The methods named (all if ``None``), in the study's order.

    Raises:
        InvalidParameter: a name that is not a study method.
    """
    every = study_methods()
    if names is None:
        return every
    known = {m.label for m in every}
    bad = [n for n in names if n not in known]
    if bad:
        raise InvalidParameter(f"methods must be among {sorted(known)}, got {bad[0]!r}")
    return tuple(m for m in every if m.label in names)


def parameters(methods: tuple[StudyMethod, ...]) -> dict[str, Any]:
    """The methods' parameters for ``summary.json``: label -> objective and its keyword arguments."""
    return {
        m.label: {
            "method": m.method,
            **dict(m.kwargs),
            "rule": "paper escape velocity's speed at match_distance"
            if "gain" in dict(m.kwargs)
            else "parameter table",
        }
        for m in methods
    }


def check_methods(names: tuple[str, ...] | None) -> tuple[str, ...] | None:
    """``names`` without duplicates or :class:`InvalidParameter`; the heavy check is :func:`select`."""
    if names is not None and len(set(names)) != len(names):
        raise InvalidParameter(f"methods must not repeat, got {list(names)}")
    return names
