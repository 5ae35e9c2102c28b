"""The public API: its runs are the library's own simulations, its scenes are what they say."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from robot import api
from robot.model import RobotModel, q0_of
from robot.objectives import EscapeVelocity
from robot.sim import Obstacles, SimParams, Simulation
from robot.trajectory import Line


def test_a_run_is_the_simulation_built_by_hand(robot: RobotModel) -> None:
    """Section 6.2 through the API against the same Simulation built directly: same steps."""
    scene = api.Scene(
        obstacles=(api.sphere((0.0, -0.06, 0.6), 0.0),),
        task=api.line(),
        method="escape-velocity",
        method_params=(("v_m", 20.0), ("length_scale", 1.0)),
        duration=0.5,
    )
    result = api.run(robot, scene)
    data = robot.model.createData()
    import pinocchio as pin

    pin.framesForwardKinematics(robot.model, data, q0_of(robot))
    x0 = tuple(map(float, data.oMf[robot.tool_frame_id].translation))
    sim = Simulation(
        robot,
        SimParams(objective=EscapeVelocity(v_m=20.0, length_scale=1.0)),
        Obstacles.of([[0.0, -0.06, 0.6]]),
        Line(x0),  # type: ignore[arg-type]
        record_capacity=501,
    )
    for _ in range(500):
        sim.step()
    assert result.summary["steps"] == 500
    assert_allclose(result.arrays["q"], sim.recorder.view("q"), atol=1e-12)
    assert_allclose(result.arrays["error"], sim.recorder.view("error"), atol=1e-12)
    cols = result.columns()
    assert_allclose(cols["q_1"], result.arrays["q"][:, 0], atol=0)
    assert_allclose(cols["link_min_upper_arm"], result.arrays["link_min"][:, 1], atol=0)


@pytest.mark.parametrize("radius", [0.01, 0.05, 0.2])
def test_a_capsule_runs_as_spheres_that_cover_it_to_3_percent_of_its_radius(radius: float) -> None:
    a, b = np.array([0.1, -0.2, 0.3]), np.array([0.4, 0.3, 0.5])
    spheres = api.sphere_chain(api.capsule(a, b, radius))
    centres = np.array([c for c, _ in spheres])
    gaps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    assert_allclose(centres[0], a, atol=1e-15)
    assert_allclose(centres[-1], b, atol=1e-15)
    assert gaps.max() <= api.CHAIN_SPACING * radius + 1e-12
    # every point of the capsule deeper than the dip r (1 - sqrt(1 - s^2 / 4 r^2)) is in a sphere
    s = gaps.max()
    dip = radius * (1 - math.sqrt(1 - s**2 / (4 * radius**2)))
    assert dip <= 0.032 * radius
    rng = np.random.default_rng(1)
    u = (b - a) / np.linalg.norm(b - a)
    side = np.cross(u, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    for t in rng.uniform(0, 1, 200):
        ang = rng.uniform(0, 2 * math.pi)
        w = math.cos(ang) * side + math.sin(ang) * np.cross(u, side)
        p = a + t * (b - a) + (radius - dip - 1e-9) * w
        assert np.linalg.norm(centres - p, axis=1).min() <= radius


def test_waypoints_pass_through_every_point_and_motions_follow_their_formula(robot: RobotModel) -> None:
    points = [(0.45, 0.0, 0.75), (0.45, 0.08, 0.75)]
    amp, f, phase = (0.0, 0.05, 0.0), 0.5, 0.3
    scene = api.Scene(
        obstacles=(
            api.sphere((0.3, -0.3, 0.3), 0.02, api.motion("sinusoid", amplitude=amp, frequency=f, phase=phase)),
        ),
        task=api.waypoints(points, speed=0.1, ramp=0.3),
        method="escape-velocity",
        method_params=(("v_m", 0.5), ("length_scale", 0.1)),
    )
    legs = api.tasks_of(scene, np.array([0.49, 0.0, 0.784]))
    assert len(legs) == 2 and legs[1][0] == pytest.approx(legs[0][1].duration)
    end = legs[1][0] + legs[1][1].duration
    result = api.run(robot, scene, duration=end + 1.0)
    t, x_d = result.arrays["t"].reshape(-1), result.arrays["x_d"]
    for t_end, p in zip([legs[0][1].duration, end], points, strict=True):
        k = int(np.searchsorted(t, t_end - 1e-3))  # the leg's last step: its end, within a step of ramp
        assert_allclose(x_d[k], p, atol=1e-6)
    assert result.arrays["error"][-1] < 1e-3
    motion = api.obstacle_motion(scene)
    for tt in (0.0, 0.7, 1.9):
        expected = np.array([0.3, -0.3, 0.3]) + np.array(amp) * math.sin(2 * math.pi * f * tt + phase)
        assert_allclose(motion.at(tt).centres[0], expected, atol=1e-15)


def test_a_scene_for_another_arm_refuses_a_q0_of_the_wrong_size(robot: RobotModel) -> None:
    scene = api.Scene(q0_deg=(0.0, 10.0, 0.0), task=api.hold(), duration=0.01)
    with pytest.raises(api.InvalidParameter, match="q0_deg has 3 angles but the arm lwa4 7 joints"):
        api.run(robot, scene)
