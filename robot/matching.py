"""Matching a baseline's gain to the escape velocity: the project's two rules, in one place.

The distance objectives of section 2 (:class:`~robot.objectives.ReciprocalDistance`,
:class:`~robot.objectives.MinDistance`, :class:`~robot.objectives.SquaredDistance`) each have a
gain k of Eq. (16) whose unit differs per method ([m^3/s], [m/s], [1/s]) and which the paper
never gives. Comparing them with the escape velocity of Eq. (18) needs a rule that picks k.
The project uses two, each where it fits:

* :func:`equal_null_space_speed_gain` -- the rule of the paper runs (``lwa4-avoid run``,
  section 6.1: "compare methods at the same initial null-space speed"). k is such that the
  baseline's initial null-space speed ``||(I - J+J) g||``, at rest at q0, equals a target (the
  escape-velocity run's). It depends on the whole scene: robot, q0, obstacles and the
  controller's task axes and damping. It is measured by the simulation itself: one step from
  rest records ``e_N_norm = ||(I - J+J) (g - v)||`` of Eq. (12), which at ``v = 0`` is
  ``||(I - J+J) g||``. The sub-task vector is linear in the gain (``g = k grad f``, Eq. 16),
  so one step at unit gain gives ``k = target / speed(k = 1)``.
* :func:`equal_escape_speed_gain` -- the rule of the interactive server and the bench. k is
  such that the baseline asks for the reference objective's escape speed at one distance
  ``d_ref``: ``k = s_ref(d_ref) / s_1(d_ref)`` with ``s_1`` the baseline's escape speed at unit
  gain. It depends only on the two objectives and ``d_ref``, not on the scene, so it stays put
  while the user drags obstacles.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from robot.errors import InvalidParameter
from robot.model import RobotModel
from robot.objectives import METHODS, Objective, make_objective
from robot.params import param
from robot.sim import Obstacles, SimParams, Simulation

FloatArray = npt.NDArray[np.float64]

BASELINES = tuple(name for name, cls in METHODS.items() if "gain" in cls.__dataclass_fields__)
"""Names of the objectives that have a gain k (the distance objectives of section 2)."""


def _check_baseline(method: str) -> None:
    if method not in BASELINES:
        raise InvalidParameter(f"method must be a baseline with a gain, one of {sorted(BASELINES)}, got {method!r}")


def initial_null_space_speed(
    robot: RobotModel, params: SimParams, obstacles: Obstacles, q0: FloatArray | None = None
) -> float:
    """``||(I - J+J) g||`` at rest at ``q0`` [rad/s], as the controller computes it.

    One step of a fresh :class:`~robot.sim.Simulation` from rest; its recorded ``e_N_norm``
    is Eq. (12)'s ``||(I - J+J) g - thetad_N||`` with ``thetad_N = 0``.

    Args:
        robot: The model (full or reduced).
        params: Controller, objective and step of the run.
        obstacles: The scene's obstacles.
        q0: Configuration ``(nq,)`` [rad]; default the project's q0.
    """
    sim = Simulation(robot, params, obstacles, q0=q0, record_capacity=1)
    sim.step()
    return float(sim.recorder.e_N_norm[0])


def equal_null_space_speed_gain(
    robot: RobotModel,
    params: SimParams,
    obstacles: Obstacles,
    method: str,
    target: float,
    q0: FloatArray | None = None,
) -> float:
    """Gain of the baseline ``method`` whose initial null-space speed equals ``target``.

    The paper runs' rule (module docstring). ``params.objective`` is ignored: the baseline
    at unit gain takes its place.

    Args:
        robot: The model (full or reduced).
        params: Controller and step of the run.
        obstacles: The scene's obstacles.
        method: A name from :data:`BASELINES`.
        target: Initial null-space speed to match [rad/s], e.g. the escape-velocity run's
            :func:`initial_null_space_speed`.
        q0: Configuration ``(nq,)`` [rad]; default the project's q0.

    Returns:
        k [the method's unit], in the table's range of ``gain``.

    Raises:
        InvalidParameter: not a baseline, a negative or non-finite target, a scene in which
            the baseline produces no null-space motion, or a gain beyond the table's range.
    """
    _check_baseline(method)
    if not (math.isfinite(target) and target >= 0.0):
        raise InvalidParameter(f"target null-space speed must be finite and >= 0 rad/s, got {target}")
    unit_params = replace(params, objective=make_objective(method, gain=1.0))
    unit = initial_null_space_speed(robot, unit_params, obstacles, q0)
    if not unit > 0.0:
        raise InvalidParameter(f"{method} produces no null-space motion in this scene at q0")
    return param("gain").check(target / unit, f"{method} gain for {target:g} rad/s of null-space speed")


def equal_escape_speed_gain(method: str, reference: Objective, d_ref: float) -> float:
    """Gain of the baseline ``method`` that asks for ``reference``'s escape speed at ``d_ref``.

    The server's and bench's rule (module docstring): ``k = s_ref(d_ref) / s_1(d_ref)``,
    capped at the largest ``gain`` of the parameter table (``robot.params``).

    Args:
        method: A name from :data:`BASELINES`.
        reference: The objective to match, typically an :class:`~robot.objectives.EscapeVelocity`.
        d_ref: Matching distance [m], in the table's range of ``match_distance``.

    Returns:
        k [the method's unit].

    Raises:
        InvalidParameter: not a baseline, ``d_ref`` out of range, or a reference speed that
            is negative or not finite.
    """
    _check_baseline(method)
    d = np.array([param("match_distance").check(d_ref, "d_ref")])
    s_ref = float(reference.escape_speed(d)[0])
    if not (math.isfinite(s_ref) and s_ref >= 0.0):
        raise InvalidParameter(f"reference escape speed at d_ref = {d[0]:g} m must be finite and >= 0, got {s_ref}")
    s_unit = float(make_objective(method, gain=1.0).escape_speed(d)[0])
    if not s_unit > 0.0:
        raise InvalidParameter(f"{method} asks for no escape speed at d_ref = {d[0]:g} m")
    return min(s_ref / s_unit, param("gain").hi)
