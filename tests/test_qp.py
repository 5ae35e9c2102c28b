"""The control-barrier QP (``cbf-qp``): its rows against Pinocchio and finite differences, its
solution against its KKT conditions, its command against Eq. (11)-(13) when nothing is in range,
and its barriers measured on random scenes."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose
from reference import RefSim, point_jacobian

from robot import controller as ctl
from robot import kernels as K
from robot import model as robot_model
from robot.errors import InvalidParameter
from robot.motion import ConstantApproach, obstacles_at
from robot.objectives import BarrierQp, MinDistance
from robot.sim import Obstacles, SimParams, Simulation
from robot.trajectory import Line

FAR = Obstacles.of([[1.5, 1.5, 2.0]], [0.05])


def _tip(rob: robot_model.RobotModel) -> tuple[float, float, float]:
    data = rob.model.createData()
    pin.framesForwardKinematics(rob.model, data, robot_model.q0_of(rob))
    return tuple(map(float, data.oMf[rob.tool_frame_id].translation))  # type: ignore[return-value]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_point_motion_is_the_point_jacobian_and_its_derivative(robot: robot_model.RobotModel, seed: int) -> None:
    """J_c against Pinocchio's point Jacobian; Jdot_c v against the second central difference of
    the point along q(t) = q + t v (so that qdd = 0)."""
    rng = np.random.default_rng(seed)
    model = robot.model
    data = model.createData()
    q = pin.randomConfiguration(model)
    v = rng.normal(0.0, 1.0, model.nv)
    pin.computeJointJacobiansTimeVariation(model, data, q, v)
    for prim in robot.collision.primitives:
        joint = prim.joint
        c = data.oMi[joint].act(np.array(prim.centre) + 0.3 * rng.normal(size=3))
        nj = int(model.idx_vs[joint] + model.nvs[joint])
        Jc, vel, acc, omega = np.empty((3, model.nv)), np.empty(3), np.empty(3), np.empty(3)
        K.point_motion(data.J, data.dJ, nj, c, v, Jc, vel, acc, omega)
        J_ref = point_jacobian(model, data, joint, c)
        assert_allclose(Jc, J_ref, atol=1e-12)
        assert_allclose(vel, J_ref @ v, atol=1e-12)
        J6 = pin.getJointJacobian(model, data, joint, pin.WORLD)
        assert_allclose(omega, J6[3:] @ v, atol=1e-12)
        local = data.oMi[joint].actInv(c)

        def at(t: float, local: np.ndarray = local, joint: int = joint) -> np.ndarray:
            d = model.createData()
            pin.forwardKinematics(model, d, q + t * v)
            return d.oMi[joint].act(local)

        h = 1e-4
        acc_fd = (at(h) - 2.0 * at(0.0) + at(-h)) / h**2
        assert_allclose(acc, acc_fd, atol=2e-5 * max(1.0, np.abs(acc).max()))


def _segment_distance(a: np.ndarray, b: np.ndarray, o: np.ndarray) -> float:
    e = b - a
    s = np.clip((o - a) @ e / (e @ e), 0.0, 1.0) if e @ e > 0 else 0.0
    return float(np.linalg.norm(a + s * e - o))


@pytest.mark.parametrize("seed", range(6))
def test_a_pairs_second_derivative_is_the_rows_to_finite_differences(robot: robot_model.RobotModel, seed: int) -> None:
    """``d_dd = Jrow qdd + drift`` against the second central difference of the capsule-sphere
    distance along q(t) = q + v t + qdd t^2 / 2 and o(t) = o + v_o t + a_o t^2 / 2."""
    rng = np.random.default_rng(100 + seed)
    model = robot.model
    q = pin.randomConfiguration(model)
    v, qdd = rng.normal(0.0, 1.0, model.nv), rng.normal(0.0, 5.0, model.nv)
    k = int(rng.integers(1, len(robot.collision.primitives)))
    prim = robot.collision.primitives[k]
    data = model.createData()
    pin.computeJointJacobiansTimeVariation(model, data, q, v)
    centre, axis = np.array(prim.centre), np.array(prim.axis)

    def ends(t: float) -> tuple[np.ndarray, np.ndarray]:
        d = model.createData()
        pin.forwardKinematics(model, d, q + v * t + 0.5 * qdd * t * t)
        M = d.oMi[prim.joint]
        return M.act(centre - prim.half_length * axis), M.act(centre + prim.half_length * axis)

    a0, b0 = ends(0.0)
    # a sphere off the segment's middle (interior closest point: the sliding terms are in play)
    n = np.cross(b0 - a0, rng.normal(size=3))
    o0 = 0.5 * (a0 + b0) + 0.1 * rng.uniform(-1, 1) * (b0 - a0) + 0.12 * n / np.linalg.norm(n)
    vo, ao = rng.normal(0.0, 0.2, 3), rng.normal(0.0, 1.0, 3)

    def dist(t: float) -> float:
        a, b = ends(t)
        return _segment_distance(a, b, o0 + vo * t + 0.5 * ao * t * t) - prim.radius

    d0 = dist(0.0)
    e = b0 - a0
    s = np.clip((o0 - a0) @ e / (e @ e), 0.0, 1.0)
    u = (a0 + s * e - o0) / np.linalg.norm(a0 + s * e - o0)
    nj = int(model.idx_vs[prim.joint] + model.nvs[prim.joint])
    Jrow, work = np.empty(model.nv), np.empty((3, model.nv + 4))
    d_dot, drift = K.obstacle_pair_terms(
        data.J, data.dJ, nj, np.r_[a0, b0], prim.radius, d0, u, o0, np.r_[vo, ao], v, Jrow, work
    )
    h = 1e-4
    assert_allclose(d_dot, (dist(h) - dist(-h)) / (2 * h), atol=1e-7)
    assert_allclose(Jrow @ qdd + drift, (dist(h) - 2 * d0 + dist(-h)) / h**2, atol=2e-4)


def test_without_a_pair_in_range_the_qp_commands_eq_11_with_self_motion_damping(
    robot: robot_model.RobotModel,
) -> None:
    """Obstacle out of range, limits far: the QP's command is Eq. (11)-(13) with g = 0 (the
    reference controller with a zero-gain objective) to 1e-9."""
    cp = ctl.ControllerParams(max_joint_acceleration=1e4, compensation="full")  # the QP's N is the full one
    traj = Line(_tip(robot), speed=0.1, length=0.1)
    sim = Simulation(
        robot, SimParams(controller=cp, objective=BarrierQp()), FAR, trajectory=Line(_tip(robot), length=0.1, speed=0.1)
    )
    ref_params = SimParams(controller=cp, objective=MinDistance(gain=0.0))
    ref = RefSim(robot, ref_params, FAR, traj, robot_model.q0_of(robot), np.zeros(robot.nv))
    worst = 0.0
    for _ in range(600):
        sim.step()
        ref.step()
        worst = max(worst, float(np.abs(sim.state.last.tau - ref.log["tau"][-1]).max()))
    assert sim.snapshot().qp_status == "solved" and sim.snapshot().qp_rows == 0
    assert sim.qp_report()["qp_failed_steps"] == 0
    assert_allclose(sim.q, ref.q, atol=1e-9, rtol=0)
    assert_allclose(sim.v, ref.v, atol=1e-9, rtol=0)
    assert worst < 1e-7  # N·m: the QP's command, step by step
    assert np.abs(sim.q - robot_model.q0_of(robot)).max() > 1e-3  # the arm moved


def _approaching(robot: robot_model.RobotModel, seed: int, speed: float = 0.1) -> list[ConstantApproach]:
    """Two spheres of radius 0.03 m that start 0.12-0.2 m from a random point of the middle 60 %
    of a moving link and move straight at it (from t = 0.1 s, at 0.1 m/s: slower than the links
    can move within the LWA4's 1.26 rad/s speed limits), stopping 1 cm from where the
    link's surface started: the arm must give way by d_safe - 1 cm. (A link's end at a joint
    centre, like the shoulder, is a point no joint moves: no command can clear it.)"""
    rng = np.random.default_rng(seed)
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot_model.q0_of(robot))
    motions = []
    prims = robot.collision.primitives
    for k in rng.choice(np.arange(1, len(prims)), 2, replace=False):
        prim = prims[int(k)]
        p = data.oMi[prim.joint].act(
            np.array(prim.centre) + rng.uniform(-0.3, 0.3) * prim.half_length * 2 * np.array(prim.axis)
        )
        n = rng.normal(size=3)
        n -= (
            n
            @ np.array(data.oMi[prim.joint].rotation @ np.array(prim.axis))
            * (data.oMi[prim.joint].rotation @ np.array(prim.axis))
        )
        n /= np.linalg.norm(n)
        start = p + (prim.radius + rng.uniform(0.12, 0.2)) * n
        end = p + (prim.radius + 0.03 + 0.01) * n
        motions.append(ConstantApproach(tuple(start), tuple(end), speed, t0=0.1))
    return motions


def _run_moving(sim: Simulation, motions: list[ConstantApproach], steps: int) -> None:
    for _ in range(steps):
        sim.set_obstacles(obstacles_at(motions, [0.03] * len(motions), sim.t))
        sim.step()


@pytest.mark.parametrize("seed", range(6))
def test_the_barriers_hold_at_every_step_on_random_scenes(robot: robot_model.RobotModel, seed: int) -> None:
    """Spheres driven straight at the links: on every step solved without slack the clearance
    stays above d_safe - 1 mm (measured from the recorded distances), and the arm's limits hold."""
    qp = BarrierQp()
    sim = Simulation(
        robot, SimParams(objective=qp), trajectory=Line(_tip(robot), length=0.1, speed=0.1), record_capacity=2000
    )
    motions = _approaching(robot, seed)
    _run_moving(sim, motions, 2000)
    status = sim.recorder.view("qp_status")
    # the base column turns about its own axis: no joint moves it away, so it is not the QP's to keep
    moved = [k for k, name in enumerate(robot.collision.groups) if name != "base"]
    link_min = sim.recorder.view("link_min")[:, moved].min(axis=1)
    solved = status == K.QP_SOLVED
    # only the step where the spheres start from rest (a velocity jump no arm can follow) relaxes
    assert (status == K.QP_SLACKED).sum() <= 3 and (status == K.QP_FAILED).sum() == 0
    assert link_min[solved].min() >= qp.d_safe - 1e-3
    assert link_min.min() < qp.d_safe + 0.02  # the obstacles did come close: the barrier was at work
    report, limits = sim.qp_report(), sim.limit_report()
    assert report["qp_max_shortfall_mm"] <= 1.0
    assert limits["joint_limit_steps"] == 0
    assert limits["max_joint_speed_ratio"] <= 1.0
    assert limits["max_torque_ratio"] <= 1.0
    assert sim.collisions == 0


def test_the_qp_solution_satisfies_its_kkt_conditions(robot: robot_model.RobotModel) -> None:
    """Stationarity, primal feasibility, dual sign and complementary slackness of every step's
    solution, with barrier rows active."""
    sim = Simulation(robot, SimParams(objective=BarrierQp()), trajectory=Line(_tip(robot), length=0.1, speed=0.1))
    motions = _approaching(robot, 0, speed=0.3)
    active_steps = 0
    for _ in range(800):
        sim.set_obstacles(obstacles_at(motions, [0.03, 0.03], sim.t))
        sim.step()
        f = sim.qp
        assert f is not None
        res = f.results
        x, z = np.array(res.x), np.array(res.z)
        C, lo, up = f.C[: f.rows], f.l[: f.rows], f.u[: f.rows]
        Cx = C @ x
        tol = 1e-7
        assert np.abs(f.H @ x + f.g + C.T @ z).max() <= tol * max(1.0, np.abs(f.g).max())
        assert (Cx >= lo - tol).all() and (Cx <= up + tol).all()
        lower, upper = z < -tol, z > tol  # proxsuite's sign: z < 0 on an active lower bound
        assert not (lower & upper).any()
        # complementary slackness: a multiplier only where its bound holds with equality (the gap
        # within the primal tolerance where the multiplier is large, the product small elsewhere)
        for side, gap in ((lower, Cx - lo), (upper, up - Cx)):
            assert (np.abs(gap[side]) <= 1e-7 * np.maximum(1.0, 1.0 / np.abs(z[side]))).all()
        n_bar = f.rows - 2 * robot.nv - 1
        active_steps += bool(lower[:n_bar].any())
    assert active_steps > 50


def test_invalid_barrier_parameters_are_refused() -> None:
    with pytest.raises(InvalidParameter, match="influence"):
        BarrierQp(d_safe=0.1, influence=0.05)
    with pytest.raises(InvalidParameter, match="k1"):
        BarrierQp(k1=float("nan"))
    with pytest.raises(InvalidParameter, match="d_safe"):
        BarrierQp(d_safe=-0.01)
