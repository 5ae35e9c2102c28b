"""The simulation core: section 6.2 closed loop, recording, parameter swaps, side-by-side runs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from robot import model as robot_model
from robot.errors import InvalidParameter
from robot.objectives import EscapeVelocity, ReciprocalDistance
from robot.sim import NO_OBSTACLES, Obstacles, SimParams, Simulation
from robot.trajectory import Line, MovableTarget, trapezoid_profile

OBSTACLE_6_2 = [[0.0, -0.06, 0.6]]


@pytest.mark.parametrize("obstacles", [Obstacles.of(OBSTACLE_6_2), NO_OBSTACLES], ids=["obstacle", "free"])
def test_section_6_2_tracks_within_the_papers_bounds(robot: robot_model.RobotModel, obstacles: Obstacles) -> None:
    """Gravity-only compensation (as section 6.2): error < 5 mm throughout, < 1 mm after 4 s."""
    sim = Simulation(robot, SimParams(), obstacles)
    sim.trajectory = Line(tuple(sim.trajectory.point))
    sim.run(sim.trajectory.duration + 2.0)
    t, err = sim.recorder.view("t"), sim.recorder.view("error")
    assert np.isfinite(sim.recorder.view("q")).all()
    assert err.max() < 5e-3
    assert err[t > 4.0].max() < 1e-3
    x = sim.recorder.view("x")
    assert abs(x[0, 0] - 0.49) < 1e-3 and abs(x[-1, 0] - 0.09) < 1e-3  # 0.40 m along -x
    if len(obstacles):
        assert sim.collisions == 0
        assert np.nanmin(sim.recorder.view("distance")) > 0.0


def test_trapezoid_profile_of_fig_11() -> None:
    line = Line((0.49, 0.0, 0.784))
    assert abs(line.duration - (2.0 + 0.34 / 0.06)) < 1e-12
    ts = np.linspace(0.0, line.duration, 20001)
    s = np.array([trapezoid_profile(t, 0.4, 0.06, 1.0)[0] for t in ts])
    sd = np.array([trapezoid_profile(t, 0.4, 0.06, 1.0)[1] for t in ts])
    assert abs(s[-1] - 0.4) < 1e-12 and abs(sd.max() - 0.06) < 1e-12
    assert_allclose(np.gradient(s, ts), sd, atol=1e-4)  # sd is the derivative of s
    x, xd, _xdd = line.sample(3.0)
    assert_allclose(x, [0.49 - 0.03 - 0.06 * 2.0, 0.0, 0.784], atol=1e-12)
    assert_allclose(xd, [-0.06, 0.0, 0.0], atol=1e-12)
    loop = Line((0.49, 0.0, 0.784), loop=True)
    assert_allclose(loop.sample(line.duration * 2)[0], [0.49, 0.0, 0.784], atol=1e-12)


def test_movable_target_keeps_acceleration_bounded() -> None:
    target = MovableTarget((0.5, 0.0, 0.5), omega=4.0, max_acc=2.0)
    target.goal = (0.2, 0.3, 0.6)
    acc = []
    for _ in range(4000):
        target.advance(1e-3)
        acc.append(np.linalg.norm(target.sample(0.0)[2]))
    assert max(acc) <= 2.0 + 1e-12
    assert_allclose(target.sample(0.0)[0], [0.2, 0.3, 0.6], atol=1e-4)


def test_parameter_swap_takes_effect_on_the_next_step(robot: robot_model.RobotModel) -> None:
    sim = Simulation(robot, SimParams(objective=EscapeVelocity(v_m=1.0)), Obstacles.of(OBSTACLE_6_2))
    sim.step()
    g1 = sim.snapshot().g
    sim.params = dataclasses.replace(sim.params, objective=EscapeVelocity(v_m=3.0))
    sim.step()
    # g is linear in v_m: after one 1 ms step the configuration barely moved
    assert_allclose(sim.snapshot().g, 3.0 * g1, rtol=1e-4, atol=1e-12)
    with pytest.raises(InvalidParameter):
        sim.params = "fast"  # type: ignore[assignment]


def test_two_simulations_are_independent(robot: robot_model.RobotModel) -> None:
    obs = Obstacles.of(OBSTACLE_6_2)
    a = Simulation(robot, SimParams(), obs)
    b = Simulation(robot, SimParams(objective=ReciprocalDistance(gain=1e-3)), obs)
    solo = Simulation(robot, SimParams(), obs)
    for _ in range(300):
        a.step()
        b.step()
        solo.step()
    assert_allclose(a.q, solo.q, atol=0.0)  # interleaving another arm changes nothing
    assert np.abs(a.q - b.q).max() > 1e-3


def test_recorder_is_a_bounded_ring_buffer(robot: robot_model.RobotModel) -> None:
    sim = Simulation(robot, SimParams(), Obstacles.of(OBSTACLE_6_2), record_capacity=100)
    for _ in range(250):
        sim.step()
    t = sim.recorder.view("t")
    assert len(t) == 100
    assert_allclose(t, np.arange(150, 250) * 1e-3, atol=1e-12)
