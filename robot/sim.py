"""The simulation core: state, parameters, obstacles, one 1 kHz step, cheap recording.

One :class:`Simulation` owns its :class:`SimState` (``q, v``, the clock and counters, the
previous step's ``g``, two alternating sets of step outputs), its own ``pin.Data``, the
current frozen :class:`SimParams` (replaced whole, never mutated) and the obstacles.
:meth:`Simulation.step` makes Pinocchio's C++ calls and hands the state to the two compiled
stages of :mod:`robot.kernels`:

    crba, gravity (or nonLinearEffects), computeJointJacobiansTimeVariation   (Pinocchio)
    control_step: distances, g (Eq. 17-18), J+ (Eq. 8), Eq. (12)-(13), tau (Eq. 11)
    a = aba(q, v, tau)                                                          (Pinocchio)
    plant_step:   v <- v + a dt; q <- q + v dt, limits, checks, collisions, recorder row

The plant is semi-implicit Euler: symplectic, first order, stable at 1 kHz for the paper's
gains (the fast pole of s^2 + Kv s + Kp at -199 rad/s gives dt*|s| = 0.2).
Several simulations are independent objects and can run side by side.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from robot import controller as ctl
from robot import kernels as K
from robot.distances import PairDistances, by_group, distances_at
from robot.errors import InvalidParameter, SimulationDiverged, check_range
from robot.model import RobotModel, q0_of
from robot.objectives import BarrierQp, EscapeVelocity, Objective
from robot.obstacles import MAX_OBSTACLES, NO_OBSTACLES, Obstacles
from robot.params import default, param
from robot.qp import BarrierFilter
from robot.state import Recorder, SimState, Snapshot, StepOutputs
from robot.trajectory import Hold, Trajectory

FloatArray = npt.NDArray[np.float64]

MAX_TASK_ERROR = 0.5
"""Tip error beyond the unavoidable one (a goal out of reach) at which the closed loop is
declared diverged [m]; see :func:`robot.kernels.error_bound`."""
MAX_JOINT_SPEED = 50.0
"""Joint speed beyond which the closed loop is declared diverged [rad/s]."""
QP_STATUS = ("off", "solved", "slack", "failed")
"""Snapshot names of the QP's status codes (``robot.kernels.QP_*``)."""
MAX_RECORD_ROWS = 2_000_000
"""Largest recorder capacity (rows); the recorder is a preallocated ring buffer."""


@dataclass(frozen=True)
class SimParams:
    """Everything that sets how the loop behaves; replace whole with ``dataclasses.replace``."""

    controller: ctl.ControllerParams = field(default_factory=ctl.ControllerParams)
    """Gains and options of Eq. (11)-(13)."""
    objective: Objective = field(default_factory=EscapeVelocity)
    """Sub-task objective (Eq. 16-18)."""
    dt: float = default("dt")
    """Fixed step [s] (1 kHz)."""
    joint_limits: Literal["flag", "clamp"] = "flag"
    """What the plant does at the URDF position limits: "flag" (the paper applies no limits;
    the step is marked ``at_joint_limit``) or "clamp" (hold the joint at its limit and stop the
    motion into it)."""
    torque_limits: Literal["flag", "saturate"] = "flag"
    """What the plant does with torques past the URDF effort limits: "flag" (applied as
    commanded, marked ``torque_over_limit``) or "saturate" (clipped at the limit)."""

    def __post_init__(self) -> None:
        param("dt").check(self.dt)
        if not isinstance(self.controller, ctl.ControllerParams):
            raise InvalidParameter(f"controller must be a ControllerParams, got {self.controller!r}")
        if self.joint_limits not in ("flag", "clamp"):
            raise InvalidParameter(f"joint_limits must be 'flag' or 'clamp', got {self.joint_limits!r}")
        if self.torque_limits not in ("flag", "saturate"):
            raise InvalidParameter(f"torque_limits must be 'flag' or 'saturate', got {self.torque_limits!r}")
        if not isinstance(getattr(self.objective, "kernel_code", None), int) or not callable(
            getattr(self.objective, "kernel_prm", None)
        ):
            raise InvalidParameter(
                f"objective must be one of the objectives of robot.objectives, got {self.objective!r}"
            )


__all__ = ["MAX_OBSTACLES", "NO_OBSTACLES", "Obstacles", "Recorder", "SimParams", "SimState", "Simulation", "Snapshot"]


class Simulation:
    """One arm, one controller, one set of obstacles.

    Args:
        robot: Loaded model (full or reduced).
        params: Initial parameters.
        obstacles: Initial obstacles.
        trajectory: Desired tip motion; defaults to holding the tip where it starts.
        q0: Initial configuration ``(nq,)`` [rad]; defaults to the project's q0.
        record_capacity: Rows kept by the recorder (a ring buffer).
        record_every: Record one row every this many steps.
    """

    def __init__(
        self,
        robot: RobotModel,
        params: SimParams | None = None,
        obstacles: Obstacles = NO_OBSTACLES,
        trajectory: Trajectory | None = None,
        q0: FloatArray | None = None,
        record_capacity: int = 20000,
        record_every: int = 1,
    ) -> None:
        if not isinstance(obstacles, Obstacles):
            raise InvalidParameter(f"obstacles must be an Obstacles (use Obstacles.of), got {type(obstacles).__name__}")
        capacity = check_range("record_capacity", record_capacity, 1, MAX_RECORD_ROWS, unit="rows")
        every = check_range("record_every", record_every, 1, 1e6, unit="steps")
        if capacity != int(capacity) or every != int(every):
            raise InvalidParameter(
                f"record_capacity and record_every must be integers, got {record_capacity}, {record_every}"
            )
        if params is not None and not isinstance(params, SimParams):
            raise InvalidParameter(f"params must be a SimParams, got {params!r}")
        self.robot = robot
        self.model = robot.model
        self._data = robot.model.createData()
        self.collision = robot.collision
        self.q_init = q0_of(robot) if q0 is None else self._checked_q0(q0)
        self.record_every = int(every)
        nv = int(self.model.nv)
        self.n_links = len(self.collision.groups)
        self._limits = np.ascontiguousarray(
            np.vstack(
                [
                    self.model.lowerPositionLimit,
                    self.model.upperPositionLimit,
                    self.model.effortLimit,
                    self.model.velocityLimit,
                ]
            )
        )
        self._geo = self.collision.geo
        self._pair_index = self.collision.pair_index
        self._prm = np.zeros(K.P_N)
        n_obs = len(obstacles)
        self.state = SimState(nv, self._n_pairs(n_obs), (self._outputs(n_obs), self._outputs(n_obs)))
        self.recorder = Recorder(int(capacity), nv, self.n_links, n_obs, self.state.clock)
        self.obstacles = obstacles
        self._params = params or SimParams()
        self._set_prm(self._params)
        self.trajectory = trajectory if trajectory is not None else self._hold_start()
        self.reset()

    # ----------------------------------------------------------------- set-up
    def _n_pairs(self, n_obs: int) -> int:
        return len(self.collision) * n_obs + len(self.collision.self_pairs)

    def _outputs(self, n_obs: int) -> StepOutputs:
        return StepOutputs(int(self.model.nv), len(self.collision), n_obs, len(self.collision.self_pairs))

    def _set_prm(self, p: SimParams) -> None:
        cp, robot, prm = p.controller, self.robot, self._prm
        tool_joint = robot.tool_joint
        prm[:] = 0.0
        prm[K.P_KP], prm[K.P_KV], prm[K.P_KN] = cp.kp, cp.kv, cp.kn
        prm[K.P_DAMPING], prm[K.P_SIGMA], prm[K.P_DT] = cp.damping, cp.sigma_threshold, p.dt
        prm[K.P_OBJ] = p.objective.kernel_code
        prm[K.P_OBJ_A : K.P_OBJ_C + 1] = p.objective.kernel_prm()
        prm[K.P_BACKWARD] = 1.0 if cp.gdot == "backward" else 0.0
        prm[K.P_CLAMP] = 1.0 if p.joint_limits == "clamp" else 0.0
        prm[K.P_MAX_SPEED], prm[K.P_MAX_ERROR] = MAX_JOINT_SPEED, MAX_TASK_ERROR
        prm[K.P_REACH] = robot.reach
        prm[K.P_REACH_CENTRE : K.P_REACH_CENTRE + 3] = robot.reach_centre
        prm[K.P_TOOL_LOCAL : K.P_TOOL_LOCAL + 3] = robot.tool_local
        prm[K.P_TOOL_POSE] = self.collision.pose_joints.index(tool_joint)
        prm[K.P_TOOL_NJ] = 0 if tool_joint == 0 else int(self.model.idx_vs[tool_joint] + self.model.nvs[tool_joint])
        rows = cp.task_rows
        if len(rows) > self.model.nv:
            raise InvalidParameter(f"the task has {len(rows)} rows but the arm only {self.model.nv} joints")
        prm[K.P_M] = len(rows)
        prm[K.P_AXES : K.P_AXES + len(rows)] = rows
        prm[K.P_ORIENT] = {"none": K.ORIENT_NONE, "level": K.ORIENT_LEVEL, "pose": K.ORIENT_POSE}[cp.orientation]
        tool_frame = self.model.frames[robot.tool_frame_id]
        prm[K.P_TOOL_ROT : K.P_TOOL_ROT + 9] = np.asarray(tool_frame.placement.rotation).reshape(-1)
        prm[K.P_TOOL_DIR : K.P_TOOL_DIR + 3] = cp.tool_direction
        prm[K.P_DIR_D : K.P_DIR_D + 3] = cp.level_direction
        prm[K.P_ROT_D : K.P_ROT_D + 9] = self._start_rotation().reshape(-1)
        prm[K.P_RECORD_EVERY] = self.record_every
        prm[K.P_NV] = self.model.nv
        prm[K.P_N_GROUPS] = self.n_links
        prm[K.P_LIMITS] = 1.0 if cp.limits == "on" else 0.0
        prm[K.P_SELF_INFLUENCE] = cp.self_influence
        prm[K.P_LIMIT_MARGIN] = cp.limit_margin
        prm[K.P_A_MAX] = cp.max_joint_acceleration
        prm[K.P_TORQUE_SAT] = 1.0 if p.torque_limits == "saturate" else 0.0
        qp = p.objective if isinstance(p.objective, BarrierQp) else None
        if qp is not None:  # the QP keeps the limits itself: the command it filters is the plain Eq. (11)
            prm[K.P_QP], prm[K.P_LIMITS] = 1.0, 0.0
            prm[K.P_CBF_K1], prm[K.P_CBF_K2], prm[K.P_CBF_D_SAFE] = qp.k1, qp.k2, qp.d_safe
            prm[K.P_CBF_INFLUENCE], prm[K.P_CBF_SLACK_WEIGHT] = qp.influence, qp.slack_weight
            prm[K.P_CBF_TASK_WEIGHT] = qp.task_weight
        self._new_filter(len(self.obstacles))
        # The QP writes its barriers on the acceleration the plant will have: its N is always the
        # full one (Coriolis and gravity), whatever the paper's controller would use.
        compensation = "full" if qp is not None else cp.compensation
        self._gravity_only = compensation == "gravity"
        # Addresses of this simulation's own pin.Data arrays, read in place by the kernels.
        self._ptrs = K.pointer_table(self._data, self.collision.pose_joints, compensation)

    def _new_filter(self, n_obs: int) -> None:
        """A fresh QP for ``n_obs`` obstacles when the method is ``cbf-qp`` (else none)."""
        self._filter = None
        if self._prm[K.P_QP] > 0.0:
            c = self.collision
            self._filter = BarrierFilter(int(self.model.nv), len(c), n_obs, len(c.self_pairs))

    def _start_rotation(self) -> FloatArray:
        """The tool's world rotation at the initial configuration (what "pose" holds)."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, self.q_init)
        return np.array(data.oMf[self.robot.tool_frame_id].rotation)

    def _hold_start(self) -> Hold:
        pin.framesForwardKinematics(self.model, self._data, self.q_init)
        p = self._data.oMf[self.robot.tool_frame_id].translation
        return Hold((float(p[0]), float(p[1]), float(p[2])))

    def _checked_q0(self, q0: object) -> FloatArray:
        try:
            q = np.array(q0, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise InvalidParameter(f"q0 must be {self.model.nq} finite joint angles [rad], got {q0!r}") from None
        if q.shape != (self.model.nq,) or not np.isfinite(q).all():
            raise InvalidParameter(f"q0 must be {self.model.nq} finite joint angles [rad], got {q0!r}")
        return q

    def reset(self, q0: FloatArray | None = None) -> None:
        """Back to rest at the initial configuration, t = 0, recorder cleared.

        Raises:
            InvalidParameter: ``q0`` is not ``nq`` finite angles (the state is left as it was).
        """
        if q0 is not None:
            self.q_init = self._checked_q0(q0)
            self._set_prm(self._params)  # "pose" holds the orientation at the new start
        s = self.state
        s.buf[:] = 0.0
        s.clock[K.C_QP_MIN_CLEARANCE], s.clock[K.C_QP_MAX_VIOLATION] = np.inf, -np.inf
        s.st[K.ST_Q] = self.q_init
        for o in s.outputs:
            o.clear()
        s.cur, s.step_s = 0, 0.0

    # ----------------------------------------------------------------- state access
    @property
    def data(self) -> pin.Data:
        """This simulation's own ``pin.Data`` (fixed: the compiled step reads its arrays in place)."""
        return self._data

    @property
    def q(self) -> FloatArray:
        """Joint positions ``(nq,)`` [rad]: a view into the state, updated in place by each
        step (copy it to keep a value)."""
        return self.state.st[K.ST_Q]

    @q.setter
    def q(self, value: FloatArray) -> None:
        self.state.st[K.ST_Q] = self._checked_q0(value)

    @property
    def v(self) -> FloatArray:
        """Joint velocities ``(nv,)`` [rad/s]: a view into the state, as :attr:`q`."""
        return self.state.st[K.ST_V]

    @v.setter
    def v(self, value: FloatArray) -> None:
        a = np.asarray(value, dtype=float).reshape(-1)
        if a.shape != (self.model.nv,) or not np.isfinite(a).all():
            raise InvalidParameter(f"v must be {self.model.nv} finite joint speeds [rad/s], got {value!r}")
        self.state.st[K.ST_V] = a

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return float(self.state.clock[K.C_T])

    @t.setter
    def t(self, value: float) -> None:
        self.state.clock[K.C_T] = check_range("t", value, -1e7, 1e7, unit="s")

    @property
    def steps(self) -> int:
        return int(self.state.clock[K.C_STEPS])

    @property
    def collisions(self) -> int:
        """Pairs that started touching (d <= 0) since the last reset."""
        return int(self.state.clock[K.C_COLLISIONS])

    @property
    def params(self) -> SimParams:
        return self._params

    @params.setter
    def params(self, new: SimParams) -> None:
        if not isinstance(new, SimParams):
            raise InvalidParameter("params must be a SimParams")
        if new.controller.task_rows != self._params.controller.task_rows:
            raise InvalidParameter("task_axes and orientation cannot change during a run; build a new Simulation")
        self._set_prm(new)
        self._params = new

    @property
    def trajectory(self) -> Trajectory:
        return self._trajectory

    @trajectory.setter
    def trajectory(self, traj: Trajectory) -> None:
        table = getattr(traj, "task_table", None)
        if not callable(table) or np.shape(table()) != (K.TASK_N,):
            raise InvalidParameter(f"trajectory must be a Hold, Line or MovableTarget, got {traj!r}")
        self._trajectory = traj
        self._task = traj.task_table()

    def set_obstacles(self, obstacles: Obstacles) -> None:
        """Replace the obstacles (the next step sees them).

        Raises:
            InvalidParameter: ``obstacles`` is not an :class:`Obstacles` (build it with
                :meth:`Obstacles.of`, which validates it).
        """
        if not isinstance(obstacles, Obstacles):
            raise InvalidParameter(f"obstacles must be an Obstacles (use Obstacles.of), got {type(obstacles).__name__}")
        n = len(obstacles)
        if n != len(self.obstacles):
            self.recorder.resize_obstacles(n)
            s = self.state
            outputs = (self._outputs(n), self._outputs(n))
            for new, old in zip(outputs, s.outputs, strict=True):  # the last step's vectors stay readable
                new.vecs[:], new.scal[:], new.self_out[:] = old.vecs, old.scal, old.self_out
            self.state = s.resized(self._n_pairs(n), outputs)
            self.state.cur = s.cur
            self.recorder.use_clock(self.state.clock)
            self._new_filter(n)
        self.obstacles = obstacles

    @property
    def qp(self) -> BarrierFilter | None:
        """The barrier QP of the ``cbf-qp`` method (its last matrices, results, solve time), else None."""
        return self._filter

    # ----------------------------------------------------------------- step
    def distances(self) -> PairDistances:
        """Per-link distances to every obstacle at the current kinematics (after a step or FK)."""
        return distances_at(self.robot, self._data, self.obstacles.table)

    def step(self) -> None:
        """Advance one fixed step: controller (Eq. 11-13, 17-18), then the plant (ABA).

        Raises:
            SimulationDiverged: the state became non-finite or left its bounds; the state
                is left as it was before the step.
        """
        t0 = time.perf_counter()
        s = self.state
        model, data, st = self.model, self._data, s.st
        q, v = st[K.ST_Q], st[K.ST_V]
        # M and N first: they depend on q (and v) only, and may rewrite data.J with equal values.
        pin.crba(model, data, q)
        if self._gravity_only:
            pin.computeGeneralizedGravity(model, data, q)
        else:
            pin.nonLinearEffects(model, data, q, v)
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        o = s.outputs[1 - s.cur]
        ptrs, prm, geo, pairs, obs = self._ptrs, self._prm, self._geo, self._pair_index, self.obstacles.table
        K.control_step(ptrs, prm, geo, pairs, obs, self._task, self._limits, s.buf, o.buf)
        if self._filter is not None:
            self._filter.step(ptrs, prm, geo, pairs, obs, self.obstacles.motion, self._limits, s.buf, o.buf)
        pin.aba(model, data, q, v, o.vecs[K.V_TAU])
        if K.plant_step(ptrs, prm, geo, pairs, len(obs), self._limits, s.buf, o.buf, self.recorder.rows):
            raise SimulationDiverged(
                f"closed loop diverged at t = {self.t:.3f} s: tip error {o.scal[K.S_ERROR] * 1000:.1f} mm, "
                f"max joint speed {s.clock[K.C_VMAX]:.1f} rad/s (check the gains and v_m)"
            )
        s.cur = 1 - s.cur
        s.step_s = time.perf_counter() - t0

    def run(self, duration: float) -> None:
        """Step for ``duration`` seconds of simulated time."""
        n = round(check_range("duration", duration, 0.0, 3600.0, unit="s") / self._params.dt)
        for _ in range(n):
            self.step()

    def snapshot(self) -> Snapshot:
        """A copy of the latest step's quantities for another thread."""
        s = self.state
        stepped = s.clock[K.C_STEPS] > 0
        o = s.last
        n_obs = len(self.obstacles)
        if stepped and o.pairs.shape[1] == n_obs:
            pairs = by_group(self.collision, o.pairs)
        else:
            pin.forwardKinematics(self.model, self._data, s.st[K.ST_Q])
            pairs = self.distances()
        d = pairs.d
        return Snapshot(
            t=self.t,
            q=self.q.copy(),
            v=self.v.copy(),
            x=o.scal[K.S_X : K.S_X + 3].copy(),
            x_d=o.scal[K.S_XD : K.S_XD + 3].copy(),
            error=float(o.scal[K.S_ERROR]),
            e_N_norm=float(np.linalg.norm(o.vecs[K.V_EN])),
            tau=o.vecs[K.V_TAU].copy(),
            g=o.vecs[K.V_G].copy(),
            d=d,
            p_link=pairs.p_link,
            u=pairs.u,
            obstacle_centres=self.obstacles.centres.copy(),
            damping2=float(o.scal[K.S_DAMPING2]),
            sigma_min=float(o.scal[K.S_SIGMA_MIN]) if stepped else float("nan"),
            collisions=self.collisions,
            in_collision=bool((d <= 0).any()) if d.size else False,
            torque_over_limit=bool(s.clock[K.C_TORQUE_OVER]),
            at_joint_limit=bool(s.clock[K.C_AT_LIMIT]),
            step_s=s.step_s,
            steps=self.steps,
            task_scale=float(o.scal[K.S_TASK_SCALE]) if stepped else 1.0,
            saturated_joints=int(o.scal[K.S_N_SAT]),
            self_collisions=int(s.clock[K.C_SELF_COLLISIONS]),
            self_d=o.self_out[:, K.SELF_D].copy(),
            qp_status=QP_STATUS[int(o.scal[K.S_QP_STATUS])],
            qp_slack=float(o.scal[K.S_QP_SLACK]),
            qp_rows=int(o.scal[K.S_QP_ROWS]),
            self_points=np.stack(
                [o.self_out[:, K.SELF_PA : K.SELF_PA + 3], o.self_out[:, K.SELF_PB : K.SELF_PB + 3]], axis=1
            ),
        )

    def qp_report(self) -> dict[str, float | int | None]:
        """The barrier QP's figures since the last reset (empty unless the method is ``cbf-qp``).

        ``qp_slack_steps``: steps relaxed through the slack; ``qp_failed_steps``: steps the solver
        did not solve; ``qp_max_slack``: the largest slack [m/s^2]; over the steps solved without
        slack, ``qp_min_clearance_mm``, the smallest link-obstacle distance, and
        ``qp_max_shortfall_mm``, the largest shortfall of any pair below its safe distance
        (d_safe for an obstacle pair; negative: never reached).
        """
        if self._prm[K.P_QP] <= 0.0:
            return {}
        c = self.state.clock

        def mm(x: float) -> float | None:  # None: no pair was ever in range on a solved step
            return round(float(x) * 1000.0, 4) if np.isfinite(x) else None

        return {
            "qp_slack_steps": int(c[K.C_QP_SLACK_STEPS]),
            "qp_failed_steps": int(c[K.C_QP_FAILED_STEPS]),
            "qp_max_slack": round(float(c[K.C_QP_MAX_SLACK]), 6),
            "qp_min_clearance_mm": mm(c[K.C_QP_MIN_CLEARANCE]),
            "qp_max_shortfall_mm": mm(c[K.C_QP_MAX_VIOLATION]),
        }

    def limit_report(self) -> dict[str, float | int]:
        """The arm's limit figures since the last reset, as every summary reports them.

        ``joint_limit_steps``: steps with a joint at or past a position limit;
        ``max_limit_excursion_deg``: how far past (0 if never); ``max_joint_speed_ratio`` and
        ``max_torque_ratio``: peak |value| / URDF limit over all joints; ``task_scaled_steps``
        and ``null_space_limited_steps``: steps where the limits scaled the task or saturated the
        null-space motion; ``torque_over_steps``; ``max_torque_step_Nm``: the largest one-step
        change of any joint torque, the first step from rest not counted; ``self_collisions``.
        """
        c = self.state.clock
        return {
            "joint_limit_steps": int(c[K.C_LIMIT_STEPS]),
            "max_limit_excursion_deg": round(float(np.degrees(c[K.C_MAX_EXCURSION])), 4),
            "max_joint_speed_ratio": round(float(c[K.C_MAX_SPEED_RATIO]), 4),
            "max_torque_ratio": round(float(c[K.C_MAX_TORQUE_RATIO]), 4),
            "task_scaled_steps": int(c[K.C_TASK_SCALED_STEPS]),
            "null_space_limited_steps": int(c[K.C_NS_SCALED_STEPS]),
            "torque_over_steps": int(c[K.C_TORQUE_OVER_STEPS]),
            "max_torque_step_Nm": round(float(c[K.C_MAX_TORQUE_STEP]), 4),
            "self_collisions": int(c[K.C_SELF_COLLISIONS]),
        }
