"""The four objective functions: equations, signs, bounds."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from robot import model as robot_model
from robot.controller import ControllerParams
from robot.distances import segment_endpoints
from robot.errors import InvalidParameter
from robot.objectives import (
    METHODS,
    EscapeVelocity,
    MinDistance,
    ReciprocalDistance,
    SquaredDistance,
    make_objective,
)
from robot.sim import Obstacles, SimParams, Simulation

D = np.array([0.0, 0.01, 0.1, 0.5, 1.0])


def test_escape_velocity_is_eq_18() -> None:
    s = EscapeVelocity(v_m=20.0, length_scale=1.0).escape_speed(D)
    assert_allclose(s, 20.0 * np.exp(-D), rtol=1e-15)
    s_short = EscapeVelocity(v_m=5.0, length_scale=0.05).escape_speed(D)
    assert_allclose(s_short, 5.0 * np.exp(-D / 0.05), rtol=1e-15)
    # literal reading: barely decays across the workspace (exp(-0.5) = 0.61)
    assert abs(s[3] / s[0] - np.exp(-0.5)) < 1e-12


@settings(max_examples=200, derandomize=True, deadline=None)
@given(
    d=st.floats(-1.0, 10.0, allow_nan=False),
    v_m=st.floats(0.0, 100.0, allow_nan=False),
    lam=st.floats(1e-4, 10.0, allow_nan=False),
)
def test_escape_speed_never_exceeds_v_m(d: float, v_m: float, lam: float) -> None:
    s = EscapeVelocity(v_m=v_m, length_scale=lam).escape_speed(np.array([d]))[0]
    assert 0.0 <= s <= v_m


def test_baseline_gradients() -> None:
    assert_allclose(MinDistance(gain=2.0).escape_speed(D), 2.0)  # d/dd (d) = 1
    assert_allclose(SquaredDistance(gain=2.0).escape_speed(D), 4.0 * D)  # d/dd (d^2) = 2d
    rec = ReciprocalDistance(gain=2.0, d_min=1e-3).escape_speed(D)
    assert_allclose(rec[1:], 2.0 / D[1:] ** 2)  # -d/dd (1/d) = 1/d^2
    assert rec[0] == 2.0 / 1e-6  # clamped at d_min


def test_methods_by_name() -> None:
    assert set(METHODS) == {"escape-velocity", "reciprocal", "min-distance", "squared-distance", "cbf-qp"}
    obj = make_objective("escape-velocity", v_m=5.0, length_scale=0.1, gain=3.0)
    assert obj == EscapeVelocity(v_m=5.0, length_scale=0.1)
    with pytest.raises(InvalidParameter, match="method must be one of"):
        make_objective("potential-field")
    with pytest.raises(InvalidParameter, match="v_m"):
        EscapeVelocity(v_m=float("nan"))
    with pytest.raises(InvalidParameter, match="lambda"):
        EscapeVelocity(length_scale=0.0)


@pytest.mark.parametrize(
    "objective",
    [
        EscapeVelocity(v_m=10.0, length_scale=0.1),
        ReciprocalDistance(gain=1e-2),
        MinDistance(gain=3.0),
        SquaredDistance(gain=30.0),
    ],
    ids=lambda o: o.name,
)
def test_each_objective_pushes_the_link_away(robot: robot_model.RobotModel, objective) -> None:
    """A short held-tip run increases the forearm's distance to one nearby obstacle."""
    sim = Simulation(robot, SimParams(controller=ControllerParams(compensation="full"), objective=objective))
    # a point obstacle 5 cm from the surface of the forearm's middle, on its +y side
    forearm = robot.segment_roles.index("forearm")
    pin.framesForwardKinematics(robot.model, sim.data, sim.q)
    a, b = segment_endpoints(sim.data, robot)
    centre = 0.5 * (a[forearm] + b[forearm]) + np.array([0.0, 0.09, 0.0])
    sim.set_obstacles(Obstacles.of([centre]))
    sim.run(0.5)
    d = sim.recorder.view("distance")[:, forearm, 0]
    assert abs(d[0] - 0.05) < 1e-3
    assert d[-1] > d[0] + 2e-3, f"{objective.name}: {d[0]:.4f} -> {d[-1]:.4f}"
    assert sim.recorder.view("error").max() < 1e-3
