"""The thread-free stepping core: the main arm, its compare-mode ghost, statistics, history.

:class:`SimCore` steps one :class:`robot.sim.Simulation` (and, in compare mode, a ghost arm
running a baseline on the same task and obstacles) without a thread or a clock. The server's
simulation thread (:mod:`app.sim_thread`) runs it against the wall clock; the headless mode,
the soak and the benchmark drive it directly. It keeps the run statistics and a fixed-size
:class:`History` of the time series the page plots and exports.

Obstacle positions from the page (drags at ~30 Hz, panel edits) go through an
:class:`ObstacleFeed` (:class:`robot.motion.PositionFilter` per obstacle): the simulations see each obstacle move to its new position
smoothly at the simulation rate (a critically damped follower, 90 % of a small step in 130 ms
at the default 30 rad/s) instead of jumping, which Eq. (13)'s backward difference of g would
turn into a one-step torque spike. A change of count or radius applies at once. An obstacle
that moves on its own (:attr:`app.core.scenes.Obstacle.motion`, the feeding patient's head)
has its scripted position at the simulated time as its target every step.

A scene's :class:`app.core.scenes.Setup` is fixed for the life of a core: the start
configuration, the path of the line tasks and the orientation the tool holds (the model,
with its tool, is the ``robot`` the core is given). Another setup takes another core.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from app.core.scenes import Obstacle, Setup
from app.core.settings import Settings
from app.core.tasks import SHORTEST_LINE, TaskName, make_task, retime, task_from_here
from robot.errors import InvalidParameter, SimulationDiverged
from robot.model import RobotModel
from robot.motion import PositionFilter, Smoothing
from robot.sim import Obstacles, SimParams, Simulation, Snapshot
from robot.trajectory import Line, MovableTarget, Trajectory

Point = tuple[float, float, float]

FloatArray = npt.NDArray[np.float64]

HISTORY_EVERY = 10
"""One history row every this many steps (100 Hz at dt = 1 ms)."""
HISTORY_CAPACITY = 30000
"""History rows kept (a ring buffer): 5 min at 100 Hz."""
RECORD_CAPACITY = 64
"""Rows of each arm's own recorder: the core reads only the latest one every step."""


class History:
    """Thread-safe ring buffer of the time series the page plots and exports."""

    def __init__(self, columns: list[str], capacity: int = HISTORY_CAPACITY) -> None:
        self.columns = columns
        self.index = {c: i for i, c in enumerate(columns)}
        self.capacity = capacity
        self._data = np.full((capacity, len(columns)), np.nan)
        self._count = 0
        self._lock = threading.Lock()

    def append(self, row: FloatArray) -> None:
        with self._lock:
            self._data[self._count % self.capacity] = row
            self._count += 1

    def clear(self) -> None:
        with self._lock:
            self._count = 0

    def __len__(self) -> int:
        return min(self._count, self.capacity)

    @property
    def nbytes(self) -> int:
        """Memory held by the preallocated buffer [bytes] (fixed: it never grows)."""
        return int(self._data.nbytes)

    def rows(self, last: int | None = None) -> FloatArray:
        """The last ``last`` rows (all by default) in time order, copied."""
        with self._lock:
            n = min(self._count, self.capacity)
            k = n if last is None else min(int(last), n)
            end = self._count % self.capacity
            idx = (np.arange(end - k, end)) % self.capacity if self._count > self.capacity else np.arange(n - k, n)
            return self._data[idx].copy()

    def to_csv(self) -> str:
        """All rows as CSV text with a header of column names (units in the names)."""
        rows = self.rows()
        lines = [",".join(self.columns)]
        lines += [",".join("" if not math.isfinite(v) else f"{v:.9g}" for v in r) for r in rows]
        return "\n".join(lines) + "\n"


def history_columns(roles: tuple[str, ...], nv: int) -> list[str]:
    """Column names of the history; units in brackets-free suffixes (``_m``, ``_Nm``...)."""
    cols = ["t_s", "error_m", "e_N_rad_s"]
    cols += [f"clearance_{r}_m" for r in roles]
    cols += [f"tau_{j + 1}_Nm" for j in range(nv)]
    cols += ["x_m", "y_m", "z_m", "x_d_m", "y_d_m", "z_d_m"]
    cols += [f"q_{j + 1}_rad" for j in range(nv)]
    cols += ["collisions"]
    cols += ["ghost_error_m", "ghost_e_N_rad_s"]
    cols += [f"ghost_clearance_{r}_m" for r in roles]
    cols += [f"ghost_tau_{j + 1}_Nm" for j in range(nv)]
    cols += ["ghost_collisions"]
    return cols


@dataclass
class RunStats:
    """Summary of a run since the last reset (the headless mode prints it)."""

    steps: int = 0
    min_clearance: float = math.inf
    max_error: float = 0.0
    ghost_min_clearance: float = math.inf
    ghost_max_error: float = 0.0
    max_tilt: float = math.nan
    """Largest orientation error of the main arm's tool [rad] (NaN: no orientation task)."""


class ObstacleFeed:
    """The obstacles a simulation sees while their positions are updated from outside.

    Each update (a drag, a sensor) sets new *targets*; :meth:`advance` moves the filtered
    centres toward them at the simulation rate (:class:`PositionFilter`), and
    :meth:`obstacles` gives the filtered centres with the filter's velocities. An update
    that changes the number of obstacles or any radius replaces everything at once (the
    count and the sizes are never smoothed).

    Args:
        centres: Initial centres ``(n, 3)`` [m].
        radii: Radii ``(n,)`` [m] (default zeros).
        smoothing: Bandwidth and acceleration bound of the follower.
    """

    def __init__(self, centres: object, radii: object | None = None, smoothing: Smoothing | None = None) -> None:
        obs = Obstacles.of(centres, radii)
        self.radii = obs.radii.copy()
        self.filter = PositionFilter(obs.centres, smoothing)
        self._obstacles = obs

    @property
    def smoothing(self) -> Smoothing:
        return self.filter.smoothing

    @property
    def moving(self) -> bool:
        """Whether any filtered centre is still on its way to its target."""
        return self.filter.moving

    @property
    def targets(self) -> FloatArray:
        """The latest updated centres ``(n, 3)`` [m] (where the user put them)."""
        return self.filter.target.copy()

    def update(self, centres: object, radii: object | None = None) -> bool:
        """New target centres (and radii).

        Returns:
            True if the update was applied at once (another count or another radius: the
            filtered centres jump to ``centres`` at rest), False if the centres will be
            followed smoothly.

        Raises:
            InvalidParameter: values :meth:`robot.sim.Obstacles.of` refuses.
        """
        obs = Obstacles.of(centres, radii)
        if len(obs) != len(self.radii) or not np.array_equal(obs.radii, self.radii):
            self.radii = obs.radii.copy()
            self.filter.reset(obs.centres)
            self._obstacles = obs
            return True
        self.filter.set_target(obs.centres)
        return False

    def jump(self) -> None:
        """Every filtered centre to its target at once, at rest (a reset)."""
        self.filter.reset(self.filter.target)
        self._obstacles = Obstacles.of(self.filter.x, self.radii)

    def advance(self, dt: float) -> None:
        """One step of ``dt`` [s] of every follower (nothing when all have arrived)."""
        if self.filter.moving:
            self.filter.advance(dt)
            self._obstacles = Obstacles.of(self.filter.x, self.radii, self.filter.v)

    def obstacles(self) -> Obstacles:
        """Filtered centres, radii and the filter's velocities (validated)."""
        return self._obstacles


class SimCore:
    """The main arm and, in compare mode, a ghost arm running a baseline; no thread, no clock.

    Args:
        robot: Loaded full model.
        settings: Initial live settings.
        obstacles: Initial obstacles.
        record_capacity: Rows of each arm's recorder (every step is recorded; the statistics
            read the latest row).
        smoothing: Follower of updated obstacle positions (bandwidth, acceleration bound).
        setup: The scene's start configuration, line path and orientation (module docstring);
            ``robot`` must carry its tool.

    Attributes:
        obstacles: The obstacles as last set (where the user put them).
        scripted: Whether one of them moves on its own (kept with ``obstacles``; read every step).
        feed: What the simulations see: the filtered centres, moving toward ``obstacles``.
    """

    def __init__(
        self,
        robot: RobotModel,
        settings: Settings,
        obstacles: tuple[Obstacle, ...] = (),
        record_capacity: int = RECORD_CAPACITY,
        smoothing: Smoothing | None = None,
        setup: Setup | None = None,
    ) -> None:
        self.setup = setup or Setup()
        if robot.tool != self.setup.tool:
            raise InvalidParameter(f"the scene needs the arm with the {self.setup.tool}, got the {robot.tool}")
        self.robot = robot
        self.settings = settings
        self.obstacles = tuple(obstacles)
        self.feed = ObstacleFeed(*self._centres_radii(self.obstacles), smoothing)
        self.record_capacity = record_capacity
        self.main = self._new_sim(self._sim_params())
        self.start: tuple[float, float, float] = self.main.trajectory.point  # type: ignore[attr-defined]
        self.ghost: Simulation | None = None
        self.goal = self.start
        self.history = History(history_columns(robot.segment_roles, robot.nv))
        self.stats = RunStats()
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _new_sim(self, params: SimParams) -> Simulation:
        return Simulation(
            self.robot,
            params,
            self._obstacles(),
            q0=self.setup.q0(),
            record_capacity=self.record_capacity,
            record_every=1,
        )

    def _sim_params(self, method: str | None = None) -> SimParams:
        """The settings' parameters (for ``method``) with the setup's orientation task."""
        params = self.settings.sim_params(method)
        st = self.setup
        if st.orientation == "none":
            return params
        controller = replace(params.controller, orientation=st.orientation, tool_direction=st.tool_direction)
        return replace(params, controller=controller)

    @staticmethod
    def _centres_radii(obstacles: tuple[Obstacle, ...], t: float = 0.0) -> tuple[FloatArray, FloatArray]:
        centres = np.array([o.at(t) for o in obstacles], dtype=float).reshape(-1, 3)
        return centres, np.array([o.radius for o in obstacles], dtype=float)

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The obstacles as last set (where the user put them)."""
        return self._obstacles_set

    @obstacles.setter
    def obstacles(self, obstacles: tuple[Obstacle, ...]) -> None:
        self._obstacles_set = tuple(obstacles)
        self.scripted = any(o.motion is not None for o in self._obstacles_set)

    def _make_task(self, task: TaskName, start: Point, speed: float, t: float = 0.0) -> Trajectory:
        """The task from the start; the line tasks along the setup's path if it has one."""
        path = self.setup.path
        if path is None or task not in ("line", "loop"):
            return make_task(task, start, speed, t)
        a, b = np.asarray(path[0]), np.asarray(path[1])
        return Line(path[0], _point(b - a), float(np.linalg.norm(b - a)), speed, loop=task == "loop", t0=t)

    def _obstacles(self) -> Obstacles:
        """What the simulations see now: the feed's filtered obstacles."""
        return self.feed.obstacles()

    def _ghost_trajectory(self, traj: Trajectory) -> Trajectory:
        if isinstance(traj, MovableTarget):
            g = MovableTarget(tuple(traj.sample(0.0)[0]))  # type: ignore[arg-type]
            g.goal = traj.goal
            return g
        return traj

    def _sync_ghost(self) -> None:
        """Create, drop or re-parameterise the ghost to match ``settings.compare``."""
        s = self.settings
        if s.compare == "off":
            self.ghost = None
            return
        params = self._sim_params(s.compare)
        if self.ghost is None:
            ghost = self._new_sim(params)
            ghost.q, ghost.v, ghost.t = self.main.q.copy(), self.main.v.copy(), self.main.t
            ghost.trajectory = self._ghost_trajectory(self.main.trajectory)
            self.ghost = ghost
            self.stats.ghost_min_clearance, self.stats.ghost_max_error = math.inf, 0.0
        else:
            self.ghost.params = params

    def _set_trajectory(self, traj: Trajectory) -> None:
        self.main.trajectory = traj
        if self.ghost is not None:
            self.ghost.trajectory = self._ghost_trajectory(traj)

    def _task_from_here(self, s: Settings) -> Trajectory:
        """A new task of ``s.task`` that starts at the current desired point (no jump)."""
        t = self.main.t
        x_d = self.main.trajectory.sample(t)[0]
        here = (float(x_d[0]), float(x_d[1]), float(x_d[2]))
        if s.task == "target":
            self.goal = here
        path = self.setup.path
        if path is None or s.task not in ("line", "loop"):
            return task_from_here(s.task, here, self.start, s.task_speed, t)
        # along the path, toward its end farther from here (at least SHORTEST_LINE away)
        ends = [np.asarray(p, dtype=float) for p in path]
        far = max(ends, key=lambda e: float(np.linalg.norm(e - np.asarray(here))))
        d = far - np.asarray(here)
        return Line(
            here, _point(d), max(float(np.linalg.norm(d)), SHORTEST_LINE), s.task_speed, loop=s.task == "loop", t0=t
        )

    # ------------------------------------------------------------------ inputs
    def apply(self, new: Settings) -> None:
        """Use new settings from the next step on."""
        old, self.settings = self.settings, new
        self.main.params = self._sim_params()
        self._sync_ghost()
        if new.task != old.task:
            self._set_trajectory(self._task_from_here(new))
        elif new.task_speed != old.task_speed and isinstance(self.main.trajectory, Line):
            self._set_trajectory(retime(self.main.trajectory, self.main.t, new.task_speed))

    def set_obstacles(self, obstacles: tuple[Obstacle, ...]) -> None:
        """New obstacles for both arms.

        Same count and radii: the new centres are targets the simulations' obstacles move to
        smoothly, one step of the feed per :meth:`step`. Another count or radius: applied at
        once (the next step sees them).
        """
        self.obstacles = tuple(obstacles)
        if self.feed.update(*self._centres_radii(self.obstacles)):
            self._apply_feed()

    def _apply_feed(self) -> None:
        obs = self.feed.obstacles()
        for sim in self.sims():
            sim.set_obstacles(obs)

    def set_goal(self, goal: tuple[float, float, float]) -> None:
        """Move the target of the "target" task [m]."""
        self.goal = goal
        for sim in self.sims():
            if isinstance(sim.trajectory, MovableTarget):
                sim.trajectory.goal = goal

    def path(self) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
        """End points of the current line task [m] (None for hold and target)."""
        traj = self.main.trajectory
        if not isinstance(traj, Line):
            return None
        line = traj
        u = np.asarray(line.direction, dtype=float)
        end = np.asarray(line.start) + line.length * u / np.linalg.norm(u)
        return tuple(map(float, line.start)), (float(end[0]), float(end[1]), float(end[2]))  # type: ignore[return-value]

    def sims(self) -> list[Simulation]:
        return [self.main] if self.ghost is None else [self.main, self.ghost]

    def reset(self) -> None:
        """Both arms back to q0 at t = 0, the task from its start, history and counters cleared."""
        self.main.reset()
        self.feed.update(*self._centres_radii(self.obstacles, 0.0))
        self.feed.jump()  # obstacles at their set positions (scripted ones where they start), at rest
        self.main.set_obstacles(self.feed.obstacles())
        self.ghost = None
        self.goal = self.start
        self.main.trajectory = self._make_task(self.settings.task, self.start, self.settings.task_speed)
        self._sync_ghost()
        self.history.clear()
        self.stats = RunStats()

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """One step of every arm, then bookkeeping.

        Raises:
            robot.errors.SimulationDiverged: from either arm; that arm's state is unchanged.
        """
        main, ghost = self.main, self.ghost
        if self.scripted:  # the scripted centres at this step's time are the feed's targets
            self.feed.update(*self._centres_radii(self.obstacles, main.t))
        if self.feed.moving:
            self.feed.advance(main.params.dt)
            self._apply_feed()
        main.step()
        if ghost is not None:
            try:
                ghost.step()
            except SimulationDiverged as exc:
                raise SimulationDiverged(f"ghost arm ({self.settings.compare}): {exc}") from exc
        st = self.stats
        st.steps += 1
        rec = main.recorder
        i = (rec.count - 1) % rec.capacity
        st.min_clearance = min(st.min_clearance, float(rec.link_min[i].min()))
        st.max_error = max(st.max_error, float(rec.error[i]))
        if self.setup.orientation != "none":
            tilt = float(rec.orientation_error[i])
            st.max_tilt = tilt if math.isnan(st.max_tilt) else max(st.max_tilt, tilt)
        if ghost is not None:
            grec = ghost.recorder
            gi = (grec.count - 1) % grec.capacity
            st.ghost_min_clearance = min(st.ghost_min_clearance, float(grec.link_min[gi].min()))
            st.ghost_max_error = max(st.ghost_max_error, float(grec.error[gi]))
        if st.steps % HISTORY_EVERY == 0:
            self._record()

    def _record(self) -> None:
        m = self.main.snapshot()
        nl, nv = len(self.robot.segment_roles), self.robot.nv
        ghost_part: list[float] | FloatArray
        if self.ghost is not None:
            g = self.ghost.snapshot()
            ghost_part = np.concatenate([[g.error, g.e_N_norm], link_min(g), g.tau, [g.collisions]])
        else:
            ghost_part = np.full(2 + nl + nv + 1, np.nan)
        row = np.concatenate(
            [[m.t, m.error, m.e_N_norm], link_min(m), m.tau, m.x, m.x_d, m.q, [m.collisions], ghost_part]
        )
        self.history.append(row)

    def run_steps(self, n: int) -> None:
        for _ in range(int(n)):
            self.step()

    def summary(self, wall_s: float) -> dict[str, Any]:
        """The headless mode's JSON summary (distances in mm; None when there is no obstacle)."""
        st = self.stats
        out: dict[str, Any] = {
            "steps": st.steps,
            "sim_time_s": round(self.main.t, 6),
            "wall_s": round(wall_s, 3),
            "min_clearance_mm": round(st.min_clearance * 1000, 3) if math.isfinite(st.min_clearance) else None,
            "collisions": int(self.main.collisions),
            "max_tracking_error_mm": round(st.max_error * 1000, 4),
            "method": self.settings.method,
            "limit_avoidance": self.settings.limit_avoidance,
            "tool": self.robot.tool,
            "max_orientation_error_deg": None if math.isnan(st.max_tilt) else round(math.degrees(st.max_tilt), 4),
            **self.main.limit_report(),
            **self.main.qp_report(),
        }
        if self.ghost is not None:
            out["ghost_method"] = self.settings.compare
            gm = st.ghost_min_clearance
            out["ghost_min_clearance_mm"] = round(gm * 1000, 3) if math.isfinite(gm) else None
            out["ghost_collisions"] = int(self.ghost.collisions)
            out["ghost_max_tracking_error_mm"] = round(st.ghost_max_error * 1000, 4)
        return out


def _point(v: FloatArray) -> Point:
    return (float(v[0]), float(v[1]), float(v[2]))


def link_min(s: Snapshot) -> FloatArray:
    """Per-link clearance to the nearest obstacle ``(n_links,)`` [m] (NaN without obstacles)."""
    if s.d.shape[1] == 0:
        return np.full(s.d.shape[0], np.nan)
    return s.d.min(axis=1)
