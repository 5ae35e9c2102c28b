"""The public Python API: load a robot, build a scene, pick a method, run, read the results.

Ten lines::

    from robot import api

    robot = api.load_robot("panda")                     # or "lwa4", "xarm7", "my_arm.urdf"
    scene = api.Scene(
        obstacles=(api.sphere((0.1, -0.3, 0.6), 0.05),),
        task=api.line(direction=(0, 1, 0), length=0.2, speed=0.05),
        method="escape-velocity", method_params=(("v_m", 2.0), ("length_scale", 0.1)),
    )
    result = api.run(robot, scene, duration=3.0)
    print(result.columns()["error"].max())              # arrays by name; result.dataframe() with pandas
    api.view("panda", scene)                            # the page, on this arm and scene

A :class:`Scene` is a :class:`robot.scene_file.SceneFile`: :func:`save_scene` and
:func:`load_scene` write and read it as a scene file (``docs/SCENES.md``). Capsule obstacles
are run as chains of spheres (:func:`sphere_chain`). ``examples/`` has one script per idea.
"""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from robot import arms, scene_file
from robot.errors import InvalidParameter, SimulationDiverged
from robot.model import Geometry, RobotModel
from robot.scene_file import MotionSpec, ObstacleSpec, TaskSpec

FloatArray = npt.NDArray[np.float64]
Scene = scene_file.SceneFile
load_scene = scene_file.load
save_scene = scene_file.save
CHAIN_SPACING = 0.5
"""Spacing of the spheres that stand for a capsule obstacle, in radii: between two spheres of
radius r spaced r/2 apart the surface dips r (1 - sqrt(1 - 1/16)) = 0.032 r inside the capsule."""
COLUMNS = ("t", "x", "x_d", "error", "e_N_norm", "q", "v", "tau", "link_min", "orientation_error")
"""Recorded fields :meth:`Result.columns` returns (per step; see ``robot.state.Recorder``)."""


def load_robot(name: str | Path = "lwa4", geometry: Geometry = "fitted", **options: Any) -> RobotModel:
    """An arm by name (``lwa4``, ``panda``, ``xarm7``) or from a ``PATH.urdf``; see :func:`robot.arms.load_arm`
    (``tool_frame``, ``tool_offset`` [m], ``q0`` by joint name [rad], ``chain_end``)."""
    return arms.load_arm(name, geometry, **options)


def sphere(centre: Sequence[float], radius: float, motion: MotionSpec | None = None) -> ObstacleSpec:
    """A sphere obstacle: centre [m], radius [m], optional scripted motion (:func:`motion`)."""
    return ObstacleSpec("sphere", _vec(centre), float(radius), None, motion)


def capsule(a: Sequence[float], b: Sequence[float], radius: float, motion: MotionSpec | None = None) -> ObstacleSpec:
    """A capsule obstacle from ``a`` to ``b`` [m] of ``radius`` [m]."""
    return ObstacleSpec("capsule", _vec(a), float(radius), _vec(b), motion)


def motion(kind: str, **params: Any) -> MotionSpec:
    """A scripted motion: ``step`` (displacement [m], t0 [s]), ``approach`` (end [m], speed
    [m/s]) or ``sinusoid`` (amplitude [m], frequency [Hz], phase [rad])."""
    return MotionSpec(kind, tuple((k, _vec(v) if isinstance(v, list | tuple) else float(v)) for k, v in params.items()))


def line(
    start: Sequence[float] | None = None,
    direction: Sequence[float] = (-1.0, 0.0, 0.0),
    length: float = 0.4,
    speed: float = 0.06,
    ramp: float = 1.0,
    loop: bool = False,
    orientation: str = "none",
) -> TaskSpec:
    """A straight line (back and forth with ``loop``) from ``start`` (default: the tip at q0)."""
    return TaskSpec("loop" if loop else "line", None if start is None else _vec(start), _vec(direction), length,
                    speed, ramp, (), orientation)  # fmt: skip


def waypoints(
    points: Sequence[Sequence[float]],
    speed: float = 0.06,
    ramp: float = 0.5,
    start: Sequence[float] | None = None,
    orientation: str = "none",
) -> TaskSpec:
    """Straight lines through ``points`` in turn, each with its own ramps."""
    first = None if start is None else _vec(start)
    return TaskSpec("waypoints", first, speed=speed, ramp=ramp, points=tuple(_vec(p) for p in points),
                    orientation=orientation)  # fmt: skip


def hold(point: Sequence[float] | None = None, orientation: str = "none") -> TaskSpec:
    """Hold the tip at ``point`` (default where it starts)."""
    return TaskSpec("hold", None if point is None else _vec(point), orientation=orientation)


def _vec(v: Sequence[float]) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise InvalidParameter(f"expected 3 finite numbers [m], got {v!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


# --------------------------------------------------------------------------- building and running
def sphere_chain(o: ObstacleSpec) -> list[tuple[FloatArray, float]]:
    """The spheres ``(centre (3,), radius)`` an obstacle runs as: itself, or for a capsule
    spheres of its radius from ``a`` to ``b`` at most ``CHAIN_SPACING`` radii apart."""
    a = np.asarray(o.a)
    if o.shape == "sphere" or o.b is None:
        return [(a, o.radius)]
    b = np.asarray(o.b)
    n = max(1, math.ceil(float(np.linalg.norm(b - a)) / max(CHAIN_SPACING * o.radius, 1e-3)))
    return [(a + (b - a) * k / n, o.radius) for k in range(n + 1)]


def _motion_of(m: MotionSpec | None, p: FloatArray, centre: FloatArray) -> Any:
    from robot import motion as mo

    prm = dict(m.params) if m is not None else {}
    pt = (float(p[0]), float(p[1]), float(p[2]))
    if m is None or m.kind == "static":
        return mo.Static(pt)
    if m.kind == "step":
        return mo.Step(pt, prm["displacement"], prm.get("t0", 0.0))
    if m.kind == "approach":
        end = np.asarray(prm["end"]) + (p - centre)
        return mo.ConstantApproach(pt, (float(end[0]), float(end[1]), float(end[2])), prm["speed"])
    return mo.Sinusoid(pt, prm["amplitude"], prm["frequency"], prm.get("phase", 0.0))


def obstacle_motion(scene: Scene) -> Any:
    """The scene's obstacles as a :class:`robot.motion.ObstacleMotion` (capsules as sphere chains)."""
    from robot.motion import ObstacleMotion

    motions, radii = [], []
    for o in scene.obstacles:
        centre = np.asarray(o.a) if o.b is None else (np.asarray(o.a) + np.asarray(o.b)) / 2
        for p, r in sphere_chain(o):
            motions.append(_motion_of(o.motion, p, centre))
            radii.append(r)
    return ObstacleMotion(tuple(motions), tuple(radii), label=scene.name)


def controller_of(scene: Scene) -> Any:
    """The scene's :class:`robot.controller.ControllerParams` (its overrides, its orientation)."""
    from robot import controller as ctl

    return replace(ctl.ControllerParams(**dict(scene.controller)), orientation=scene.task.orientation)


def tasks_of(scene: Scene, x0: FloatArray) -> list[tuple[float, Any]]:
    """``(start time [s], trajectory)`` of the scene's task from the tip at q0 ``x0``; waypoints
    are one line per leg, each started when the previous one ends."""
    from robot.trajectory import Hold, Line

    t = scene.task
    start = np.asarray(t.start if t.start is not None else x0, dtype=float)
    p = (float(start[0]), float(start[1]), float(start[2]))
    if t.kind == "hold":
        return [(0.0, Hold(p))]
    if t.kind in ("line", "loop"):
        return [(0.0, Line(p, t.direction, t.length, t.speed, t.ramp, loop=t.kind == "loop"))]
    out, t0, here = [], 0.0, start
    for q in t.points:
        d = np.asarray(q) - here
        if float(np.linalg.norm(d)) < 1e-9:
            continue
        leg = Line(tuple(map(float, here)), tuple(map(float, d)), float(np.linalg.norm(d)), t.speed, t.ramp, t0=t0)  # type: ignore[arg-type]
        out.append((t0, leg))
        t0, here = t0 + leg.duration, np.asarray(q, dtype=float)
    return out or [(0.0, Hold(p))]


@dataclass(frozen=True)
class Result:
    """A run's recorded steps.

    Attributes:
        arrays: Recorded fields by name (``COLUMNS``), one row per step (``q`` is ``(n, nv)``).
        summary: ``steps``, ``simulated_s``, ``collisions``, ``diverged`` and the simulation's
            limit report.
        groups: Names of the links of ``link_min`` (the clearance to the nearest obstacle) [m].
    """

    arrays: Mapping[str, FloatArray]
    summary: Mapping[str, Any]
    groups: tuple[str, ...]

    def columns(self) -> dict[str, FloatArray]:
        """One flat column per scalar: ``t``, ``error``, ``x_0``.., ``q_1``.., ``link_min_<link>``..."""
        out: dict[str, FloatArray] = {}
        for name, a in self.arrays.items():
            if a.ndim == 1 or a.shape[1] == 1:
                out[name] = a.reshape(-1)
                continue
            labels = (
                self.groups if name == "link_min" else [str(k + (name in ("q", "v", "tau"))) for k in range(a.shape[1])]
            )
            for k, label in enumerate(labels):
                out[f"{name}_{label}"] = a[:, k]
        return out

    def dataframe(self) -> Any:
        """The columns as a pandas DataFrame (pandas is not a dependency: ImportError without it)."""
        import pandas as pd

        return pd.DataFrame(self.columns())


def simulation(
    robot: RobotModel, scene: Scene, duration: float | None = None
) -> tuple[Any, Any, list[tuple[float, Any]]]:
    """The :class:`robot.sim.Simulation` of a scene, its obstacle script and its task legs.

    Raises:
        InvalidParameter: a method parameter, q0 or the task does not fit the arm.
    """
    import pinocchio as pin

    from robot.model import q0_of
    from robot.motion import ScriptedObstacles
    from robot.objectives import make_objective
    from robot.sim import SimParams, Simulation

    q0 = q0_of(robot) if scene.q0_deg is None else np.radians(np.asarray(scene.q0_deg, dtype=float))
    if q0.shape != (robot.nv,):
        raise InvalidParameter(f"q0_deg has {q0.size} angles but the arm {robot.arm} {robot.nv} joints")
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    legs = tasks_of(scene, np.asarray(data.oMf[robot.tool_frame_id].translation))
    params = SimParams(
        controller=controller_of(scene), objective=make_objective(scene.method, **dict(scene.method_params))
    )
    motion = obstacle_motion(scene)
    n = round((scene.duration if duration is None else duration) / params.dt)
    sim = Simulation(robot, params, motion.at(0.0), legs[0][1], q0=q0, record_capacity=max(n, 1) + 1)
    return sim, ScriptedObstacles(motion), legs


def run(robot: RobotModel, scene: Scene, duration: float | None = None) -> Result:
    """Run a scene on an arm for ``duration`` [s] (default the scene's) and return its record.

    A divergence stops the run; the steps so far are returned and ``summary["diverged"]`` says why.
    """
    sim, script, legs = simulation(robot, scene, duration)
    n = sim.recorder.capacity - 1
    leg, diverged = 0, None
    try:
        for _ in range(n):
            t = sim.steps * sim.params.dt
            while leg + 1 < len(legs) and t >= legs[leg + 1][0] - 1e-12:
                leg += 1
                sim.trajectory = legs[leg][1]
            sim.set_obstacles(script.at(t))
            sim.step()
    except SimulationDiverged as exc:
        diverged = str(exc)
    arrays = {name: sim.recorder.view(name) for name in COLUMNS}
    summary = {"steps": sim.steps, "simulated_s": sim.t, "collisions": sim.collisions, "diverged": diverged,
               **sim.limit_report()}  # fmt: skip
    return Result(arrays, summary, tuple(robot.collision.groups))


def view(
    robot: str | Path | RobotModel, scene: Scene | None = None, port: int = 8080, block: bool = True
) -> subprocess.Popen[bytes]:
    """Open the page on an arm (and scene): ``lwa4-avoid serve --robot ... [--scene FILE]`` in a
    child process (the library never imports the app). The scene goes through a scene file in
    the server's export folder (``out/exports``).

    Args:
        robot: An arm's name, a URDF path, or a loaded arm of a known name.
        scene: The scene; None: the server's default.
        port: TCP port of the page (0: any free one).
        block: Wait until the server stops (Ctrl+C); else return the running process.
    """
    name = robot.arm if isinstance(robot, RobotModel) else str(robot)
    if name not in arms.ROBOTS and not name.endswith(".urdf"):
        raise InvalidParameter(f"robot: the page loads arms by name or URDF path, got {name!r}")
    cmd = [sys.executable, "-m", "app.cli", "serve", "--robot", name, "--port", str(int(port))]
    if scene is not None:
        path = save_scene(scene, Path("out/exports") / f"{scene.name or 'scene'}.json".replace("/", "_"))
        cmd += ["--scene", str(path)]
    proc = subprocess.Popen(cmd)
    if block:
        try:
            proc.wait()
        except KeyboardInterrupt:
            proc.terminate()
            proc.wait()
    return proc
