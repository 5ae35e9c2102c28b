"""One run of the study (a scene and a method) and its metrics: one row of the runs table.

The run is a :class:`robot.sim.Simulation` with the arm's limits ranked above the avoidance
(``ControllerParams.limits = "on"``), the geometry fitted to the drawn arm with its
self-collision pairs, the plant only flagging limits (so an excursion is counted, not hidden),
recording every step. The feeding family's head spheres are moved before every step.

Metrics, read from the recorder and :meth:`robot.sim.Simulation.limit_report`:

* ``collision``: any pair of the fitted geometry below 0 at a step (``distance`` < 0, or a
  contact the plant counted); ``self_collision``: a self pair below 0;
* ``min_clearance_mm``: least link-obstacle distance; ``time_below_safe_s``: time with some
  link closer than :data:`D_SAFE` (the table's ``d_safe``);
* ``max_tracking_error_mm``, ``rms_tracking_error_mm``; ``max_orientation_error_deg`` where the
  task holds an orientation (feeding: the bowl level), else NaN;
* the limit figures (position-limit steps and excursion, speed and torque ratios, largest
  torque step, task-scaled steps), ``diverged`` and the time reached.

**Success** = no collision or self-collision, tracking error under :data:`TRACKING_MM` (and the
orientation under :data:`ORIENTATION_DEG` where asked), no step at or past a position limit,
speed and torque ratios <= 1, no divergence. ``clear`` (no collision or self-collision) and
``tracked`` (the error targets met) are kept apart too.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from app.study.methods import StudyMethod
from app.study.scenes import Scene, motion_of, q0_of_family, robot_of, trajectory_of
from robot import controller as ctl
from robot import feeding_scene as fs
from robot.errors import SimulationDiverged
from robot.params import default
from robot.sim import Obstacles, SimParams, Simulation

D_SAFE = default("d_safe")
"""Distance below which a link counts as "close" for ``time_below_safe_s`` [m]: the parameter
table's ``d_safe`` (the clearance the barrier QP keeps)."""
TRACKING_MM = 5.0
"""Largest tracking error of a successful run [mm]."""
ORIENTATION_DEG = 2.0
"""Largest orientation error of a successful run where the task holds one [deg]."""


def controller_of(scene: Scene) -> ctl.ControllerParams:
    """The family's controller: the table's gains, limits on (feeding: the bowl kept level)."""
    if scene.family == "feeding":
        return fs.controller()
    axes = (0, 2) if scene.family == "planar" else (0, 1, 2)
    return ctl.ControllerParams(task_axes=axes, limits="on")


class _HeadMover:
    """The feeding family's obstacles at a time: the head's spheres carried by their rotation.

    Builds :class:`Obstacles` directly (the scripted motion was validated when the scene was
    made; validating 22 spheres every step would cost more than the step).
    """

    def __init__(self, scene: Scene) -> None:
        motion = motion_of(scene)
        assert motion is not None
        self._motions = [(k, motion.motions[k]) for k in scene.moving]
        self._centres = np.array(scene.centres, dtype=float)
        self._radii = np.array(scene.radii, dtype=float)
        self._zeros = np.zeros_like(self._centres)

    def at(self, t: float) -> Obstacles:
        c = self._centres.copy()
        for k, m in self._motions:
            c[k] = m.position(t)
        table = np.ascontiguousarray(np.column_stack([c, self._radii]).reshape(-1, 4))
        return Obstacles(c, self._radii, table, self._zeros)


def simulation_of(scene: Scene, method: StudyMethod, duration: float, dt: float) -> Simulation:
    """A fresh simulation of ``scene`` under ``method``, at rest at the family's start, recording every step."""
    params = SimParams(controller=controller_of(scene), objective=method.objective(), dt=dt)
    obstacles = Obstacles.of(np.array(scene.centres), np.array(scene.radii))
    return Simulation(
        robot_of(scene.family),
        params,
        obstacles,
        trajectory_of(scene),
        q0=q0_of_family(scene.family),
        record_capacity=round(duration / dt) + 2,
    )


def _f(x: float, nd: int = 4) -> float:
    return round(float(x), nd) if math.isfinite(x) else math.nan


def run(scene: Scene, method: StudyMethod, duration: float, dt: float) -> dict[str, Any]:
    """Simulate ``scene`` under ``method`` for ``duration`` [s] at step ``dt`` [s]: one row (module docstring)."""
    sim = simulation_of(scene, method, duration, dt)
    mover = _HeadMover(scene) if scene.moving else None
    n_steps = round(duration / dt)
    diverged = False
    t0 = time.perf_counter()
    try:
        if mover is None:
            sim.run(duration)
        else:
            for _ in range(n_steps):
                sim.set_obstacles(mover.at(sim.steps * dt))
                sim.step()
    except SimulationDiverged:
        diverged = True
    wall = time.perf_counter() - t0
    return row_of(scene, method, sim, diverged, wall)


def row_of(scene: Scene, method: StudyMethod, sim: Simulation, diverged: bool, wall: float) -> dict[str, Any]:
    """The metrics of a finished (or diverged) run, from its recorder and limit report."""
    rec = sim.recorder
    n = len(rec)
    dist = rec.view("distance").reshape(n, -1) if n else np.zeros((0, 1))
    closest = dist.min(axis=1) if dist.size else np.full(n, math.inf)
    self_min = rec.view("self_min") if n else np.zeros(0)
    err_mm = rec.view("error") * 1000.0 if n else np.zeros(1)
    orient = sim.params.controller.orientation != "none"
    ori_deg = np.degrees(rec.view("orientation_error")) if orient and n else np.full(1, math.nan)
    limits = sim.limit_report()
    dt = sim.params.dt * sim.record_every
    collision = bool((closest < 0.0).any()) or sim.collisions > 0  # the plant counts obstacle pairs only
    self_collision = bool((self_min < 0.0).any()) or limits["self_collisions"] > 0
    tracked = float(err_mm.max()) < TRACKING_MM and (not orient or float(np.nanmax(ori_deg)) < ORIENTATION_DEG)
    within = (
        limits["joint_limit_steps"] == 0
        and limits["max_joint_speed_ratio"] <= 1.0
        and limits["max_torque_ratio"] <= 1.0
    )
    clear = not collision and not self_collision
    return {
        "family": scene.family,
        "index": scene.index,
        "method": method.label,
        "on_path": scene.on_path,
        "n_obstacles": len(scene.radii),
        "start_clearance_mm": _f(scene.start_clearance * 1000.0),
        "success": bool(clear and tracked and within and not diverged),
        "clear": clear,
        "tracked": bool(tracked),
        "collision": collision,
        "self_collision": self_collision,
        "min_clearance_mm": _f(float(closest.min()) * 1000.0 if n else math.nan),
        "time_below_safe_s": _f(float((closest < D_SAFE).sum()) * dt),
        "max_tracking_error_mm": _f(float(err_mm.max())),
        "rms_tracking_error_mm": _f(float(np.sqrt(np.mean(err_mm**2)))),
        "max_orientation_error_deg": _f(float(np.nanmax(ori_deg))) if orient else math.nan,
        "joint_limit_steps": int(limits["joint_limit_steps"]),
        "max_limit_excursion_deg": float(limits["max_limit_excursion_deg"]),
        "max_joint_speed_ratio": float(limits["max_joint_speed_ratio"]),
        "max_torque_ratio": float(limits["max_torque_ratio"]),
        "max_torque_step_Nm": float(limits["max_torque_step_Nm"]),
        "task_scaled_steps": int(limits["task_scaled_steps"]),
        "diverged": diverged,
        "t_end_s": _f(sim.t),
        "wall_s": round(wall, 4),
    }


def run_scenes(
    seed: int, family: str, indices: tuple[int, ...], methods: tuple[StudyMethod, ...], duration: float, dt: float
) -> list[dict[str, Any]]:
    """Every method on every scene of a batch: the task one Dask worker runs."""
    from app.study.scenes import generate

    rows: list[dict[str, Any]] = []
    for index in indices:
        scene = generate(seed, family, index)
        rows.extend(run(scene, m, duration, dt) for m in methods)
    return rows
