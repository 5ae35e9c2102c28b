"""Distances, escape directions and closest-point Jacobians against analytic cases and coal."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose

from robot import description as desc
from robot import model as robot_model
from robot.distances import (
    CoalDistances,
    capsule_sphere,
    closest_point_jacobians,
    segment_endpoints,
    subtask_vector,
)

R = 0.04
A = np.array([[0.0, 0.0, 0.0]])
B = np.array([[0.0, 0.0, 1.0]])


def one(centre, radius=0.0):
    return capsule_sphere(A, B, R, np.array([centre], float), np.array([radius]))


def test_point_beside_the_segment() -> None:
    res = one([0.3, 0.4, 0.5])
    assert abs(res.d[0, 0] - (0.5 - R)) < 1e-15
    assert_allclose(res.u[0, 0], [-0.6, -0.8, 0.0], atol=1e-15)
    assert_allclose(res.p_link[0, 0], [0.3 * R / 0.5, 0.4 * R / 0.5, 0.5], atol=1e-15)


def test_sphere_against_capsule_end_cap() -> None:
    # Beyond the end along the axis: distance to the end sphere of the capsule.
    res = one([0.0, 0.0, 1.5], radius=0.1)
    assert abs(res.d[0, 0] - (0.5 - R - 0.1)) < 1e-15
    assert_allclose(res.u[0, 0], [0.0, 0.0, -1.0], atol=1e-15)


def test_obstacle_beside_the_links_extension_is_far_fig_6() -> None:
    """Fig. 6: an obstacle 5 cm from the axis' extension, 30 cm past the end, is 30 cm away."""
    res = one([0.05, 0.0, 1.3])
    assert abs(res.d[0, 0] - (np.hypot(0.05, 0.3) - R)) < 1e-15
    # The infinite-line distance would be 0.05 - R = 1 cm: the finite link does not see that.
    assert res.d[0, 0] > 0.25
    # The escape direction points from the obstacle to the end point, not sideways.
    assert_allclose(res.u[0, 0], -np.array([0.05, 0.0, 0.3]) / np.hypot(0.05, 0.3), atol=1e-15)


def test_penetration_and_coincident_points_are_finite_collisions() -> None:
    res = one([0.01, 0.0, 0.5], radius=0.02)
    assert abs(res.d[0, 0] - (0.01 - R - 0.02)) < 1e-15
    assert res.collision[0, 0]
    assert_allclose(res.u[0, 0], [-1.0, 0.0, 0.0], atol=1e-15)
    on_axis = one([0.0, 0.0, 0.5])
    assert abs(on_axis.d[0, 0] + R) < 1e-15
    assert np.isfinite(on_axis.u).all() and abs(np.linalg.norm(on_axis.u[0, 0]) - 1.0) < 1e-12
    assert abs(on_axis.u[0, 0] @ np.array([0.0, 0.0, 1.0])) < 1e-12  # perpendicular to the link


def scene(seed: int, n_obs: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo, hi = np.deg2rad(desc.JOINT_LOWER_DEG), np.deg2rad(desc.JOINT_UPPER_DEG)
    q = rng.uniform(lo, hi)
    centres = rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.0], (n_obs, 3))
    radii = rng.uniform(0.0, 0.1, n_obs)
    return q, centres, radii


@pytest.mark.parametrize("seed", range(5))
def test_fast_path_equals_coal(robot: robot_model.RobotModel, seed: int) -> None:
    q, centres, radii = scene(seed, 12)
    data = robot.model.createData()
    ref = CoalDistances(robot, centres, radii).compute(robot.model, data, q)
    a, b = segment_endpoints(data, robot)
    fast = capsule_sphere(a, b, R, centres, radii)
    separated = ref.d > 1e-6
    assert separated.sum() > 30
    assert_allclose(fast.d, ref.d, atol=1e-9)
    assert_allclose(fast.p_link[separated], ref.p_link[separated], atol=1e-9)
    assert_allclose(fast.u[separated], ref.u[separated], atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_closest_point_jacobian_matches_finite_differences(robot: robot_model.RobotModel, seed: int) -> None:
    q, centres, radii = scene(10 + seed, 3)
    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    a, b = segment_endpoints(data, robot)
    pairs = capsule_sphere(a, b, R, centres, radii)
    Jc = closest_point_jacobians(data, robot, pairs.p_link)
    eps = 1e-6
    for k, obj in enumerate(robot.capsule_model.geometryObjects):
        jid = obj.parentJoint
        for j in range(len(radii)):
            p_world = pairs.p_link[k, j]
            p_local = data.oMi[jid].actInv(p_world)  # the same material point of the body
            J_fd = np.zeros((3, model.nv))
            d_fd = np.zeros(model.nv)
            for c in range(model.nv):
                dq = np.zeros(model.nv)
                dq[c] = eps
                pts = []
                for s in (1, -1):
                    d2 = model.createData()
                    pin.forwardKinematics(model, d2, q + s * dq)
                    pts.append(d2.oMi[jid].act(p_local))
                J_fd[:, c] = (pts[0] - pts[1]) / (2 * eps)
            assert_allclose(Jc[k, j], J_fd, atol=1e-7)
            # grad_q d = J_c^T u (the distance rises along u)
            for c in range(model.nv):
                ds = []
                for s in (1, -1):
                    d2 = model.createData()
                    pin.forwardKinematics(model, d2, q + s * eps * np.eye(model.nv)[c])
                    aa, bb = segment_endpoints(d2, robot)
                    ds.append(capsule_sphere(aa, bb, R, centres, radii).d[k, j])
                d_fd[c] = (ds[0] - ds[1]) / (2 * eps)
            assert_allclose(Jc[k, j].T @ pairs.u[k, j], d_fd, atol=1e-6)


def test_subtask_vector_equals_explicit_jacobian_sum(robot: robot_model.RobotModel) -> None:
    q, centres, radii = scene(42, 7)
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, q)
    a, b = segment_endpoints(data, robot)
    pairs = capsule_sphere(a, b, R, centres, radii)
    speed = np.random.default_rng(0).uniform(0.1, 3.0, pairs.d.shape)
    Jc = closest_point_jacobians(data, robot, pairs.p_link)
    g_explicit = np.einsum("lokn,lok->n", Jc, speed[..., None] * pairs.u)  # Eq. (17)
    assert np.abs(g_explicit).max() > 0.1
    assert_allclose(subtask_vector(data, robot, pairs, speed), g_explicit, atol=1e-12)


def test_base_column_and_locked_joints_have_zero_jacobian(planar: robot_model.RobotModel) -> None:
    q = robot_model.q0_of(planar)
    data = planar.model.createData()
    pin.computeJointJacobians(planar.model, data, q)
    a, b = segment_endpoints(data, planar)
    pairs = capsule_sphere(a, b, R, np.array([[0.1, 0.0, 0.2], [0.3, 0.0, 0.7]]), np.zeros(2))
    Jc = closest_point_jacobians(data, planar, pairs.p_link)
    assert_allclose(Jc[0], 0.0)  # base column: joint 1 is locked in 6.1
    assert np.abs(Jc[1, :, :, 0]).max() > 0.01  # upper arm moves with joint 2
    assert_allclose(Jc[1, :, :, 1:], 0.0)  # ... and not with joints 4, 6
