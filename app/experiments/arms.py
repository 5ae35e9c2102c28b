"""``lwa4-avoid run arms``: the section 6.2 benchmark and the feeding scene on other arms.

Readings (ours; the LWA4's coordinates mean nothing to another arm):

* **Benchmark.** The arm starts at its own q0 (:func:`robot.arms.preset`); the line starts at
  its tracked point there and runs as on the LWA4 (-x, 0.40 m, 0.06 m/s cruise, 1 s ramps, 2 s
  past its end); the obstacle sits where it sits relative to the LWA4's elbow (joint 4) at the
  LWA4's q0 (``BENCHMARK_OBSTACLES - elbow_LWA4(q0)`` = (-0.139, -0.060, 0.003) m: level with
  the elbow, behind it and to the side, where the folding upper arm meets it), added to this
  arm's elbow (:func:`elbow`).
* **Feeding.** The patient, plate and path of :mod:`robot.patient` stay where they are (they are
  placed relative to the arm's base, which every arm has at the origin); the start is solved
  for this arm (damped least squares, :func:`solve_start`): the tracked point at the plate,
  its tool z axis pointing straight down (the gripper under the hand: what the spoon's bowl
  normal is on the LWA4, up, is the hand's approach axis here, down). The hand holds a spoon
  as the LWA4's flange does: the tracked point is the bowl's centre, ``SPOON_BOWL_X`` = 0.1675 m
  from the hand's axis along its x axis (``FEED_TOOL_OFFSET``); the spoon is not part of the
  collision geometry on these arms (its clearance is not measured; the hand's is).
* **Methods.** Every method, each started at the same initial null-space speed
  ``||(I - J+J) g||``: the LWA4's in its 6.2 run under the paper's reading (v_m = 20 m/s,
  lambda = 1 m, :func:`reference_speed`), as ``run feeding`` does on the LWA4; the escape
  velocity at lambda = 1 m with v_m scaled to it, each baseline at the gain that gives it. The
  escape velocity also runs at the paper's v_m = 20 m/s itself (``matched`` false), whose start
  speed depends on the arm (its size, its number of primitives); a method with no gain to
  match (the barrier QP, ``cbf-qp``, whose obstacles act through its constraints) runs at its
  own defaults (``matched`` false). The arm reading: limits on, geometry fitted to the arm's
  meshes with its self pairs.

``summary.json`` and ``arms.png`` go to ``--out`` (default ``docs/results-arms``).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from app.experiments.specs import BENCHMARK_OBSTACLES, LINE_DIRECTION, LINE_LENGTH, LINE_RAMP, RunSpec
from app.experiments.summary import run_summary
from robot import arms, patient
from robot import controller as ctl
from robot import description as desc
from robot import feeding_scene as fs
from robot.errors import InvalidParameter, SimulationDiverged
from robot.matching import equal_null_space_speed_gain, initial_null_space_speed
from robot.model import RobotModel, q0_of
from robot.model import load as load_lwa4
from robot.motion import ScriptedObstacles
from robot.objectives import METHODS, EscapeVelocity, make_objective
from robot.sim import Obstacles, SimParams, Simulation
from robot.trajectory import Line

FloatArray = npt.NDArray[np.float64]

ARMS = ("panda", "xarm7")
"""Arms run by default besides the LWA4 (whose benchmark the same code runs, for comparison)."""
V_M, LAMBDA, SPEED = 20.0, 1.0, 0.06
"""The paper's 6.2 escape velocity [m/s], length scale [m] and cruise speed [m/s]."""
FEED_SPEED = fs.CRUISE_SPEED
"""Feeding cruise speed [m/s] (as on the LWA4)."""
FEED_TOOL_OFFSET = (desc.SPOON_BOWL_X, 0.0, 0.0)
"""The spoon's bowl in the hand's tool frame [m] (feeding)."""
TOOL_DOWN = (0.0, 0.0, 1.0)
"""Tool-frame axis held pointing down in the feeding scene (the hand's approach axis)."""


def tip(robot: RobotModel, q: FloatArray) -> FloatArray:
    """World position of the tracked point at ``q`` [m]."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return np.array(data.oMf[robot.tool_frame_id].translation)


def elbow(robot: RobotModel, q: FloatArray) -> FloatArray:
    """World position of the chain's middle joint (joint ``(nv + 1) // 2``, the elbow of a
    7-joint arm) at ``q`` [m]."""
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    return np.array(data.oMi[(robot.nv + 1) // 2].translation)


def benchmark_scene(robot: RobotModel) -> tuple[Obstacles, Line]:
    """The 6.2 obstacle and line placed relative to this arm's start (module docstring)."""
    lwa4 = load_lwa4()
    offset = np.asarray(BENCHMARK_OBSTACLES[0]) - elbow(lwa4, q0_of(lwa4))
    x0 = tip(robot, q0_of(robot))
    start = (float(x0[0]), float(x0[1]), float(x0[2]))
    return Obstacles.of([elbow(robot, q0_of(robot)) + offset]), Line(
        start, LINE_DIRECTION, LINE_LENGTH, SPEED, LINE_RAMP
    )


def solve_start(robot: RobotModel, target: FloatArray, steps: int = 200, damping: float = 1e-3) -> FloatArray:
    """Damped least squares from q0 for the tracked point at ``target`` with its tool z axis down.

    ``e = (p* - p, (z x -e_z)_x, (z x -e_z)_y)``, ``dq = J^T (J J^T + damping^2 I)^-1 e``, with
    the frame Jacobian's position rows and first two rotation rows (LOCAL_WORLD_ALIGNED);
    steps clipped to 0.2 rad and the joints kept inside their limits.

    Raises:
        InvalidParameter: it does not converge to 0.1 mm and 0.1 deg (the arm cannot reach).
    """
    model, data = robot.model, robot.model.createData()
    q = q0_of(robot)
    lo, hi = model.lowerPositionLimit + 0.05, model.upperPositionLimit - 0.05
    for _ in range(steps):
        pin.framesForwardKinematics(model, data, q)
        M = data.oMf[robot.tool_frame_id]
        z = M.rotation @ np.asarray(TOOL_DOWN)
        e = np.concatenate([target - M.translation, np.cross(z, [0.0, 0.0, -1.0])[:2]])
        J = pin.computeFrameJacobian(model, data, q, robot.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)[:5]
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(5), e)
        q = np.clip(q + np.clip(dq, -0.2, 0.2), lo, hi)
    pin.framesForwardKinematics(model, data, q)
    M = data.oMf[robot.tool_frame_id]
    tilt = float(np.degrees(np.arccos(np.clip(-(M.rotation @ np.asarray(TOOL_DOWN))[2], -1, 1))))
    if np.linalg.norm(M.translation - target) > 1e-4 or tilt > 0.1:
        raise InvalidParameter(f"robot {robot.arm}: no start with the hand at the plate, pointing down")
    return q


def _params(controller: ctl.ControllerParams, method: str, gain: float | None = None, v_m: float = V_M) -> SimParams:
    """The escape velocity at ``v_m``; a baseline at ``gain``; a method without one at its defaults."""
    if method == EscapeVelocity.name:
        objective = EscapeVelocity(v_m=v_m, length_scale=LAMBDA)
    else:
        objective = make_objective(method) if gain is None else make_objective(method, gain=gain)
    return SimParams(controller=controller, objective=objective)


def reference_speed() -> float:
    """The LWA4's section 6.2 initial null-space speed under the paper's reading (v_m = 20 m/s,
    lambda = 1 m, the paper's capsules, no limits) [rad/s]: what every run here starts at."""
    lwa4 = load_lwa4()
    return initial_null_space_speed(lwa4, SimParams(), Obstacles.of(BENCHMARK_OBSTACLES), q0_of(lwa4))


def run_scene(
    robot: RobotModel, scene: str, duration: float | None = None, reference: float | None = None
) -> list[dict[str, Any]]:
    """Every method on one arm in one scene, all started at the initial null-space speed
    ``reference`` (default :func:`reference_speed`), and the escape velocity at the paper's v_m."""
    base = ctl.ControllerParams(limits="on")
    if scene == "benchmark":
        obstacles, line = benchmark_scene(robot)
        q0, controller, motion = q0_of(robot), base, None
        run_s = duration if duration is not None else line.duration + 2.0
    else:
        line = fs.feeding_line(FEED_SPEED)
        q0 = solve_start(robot, patient.plate_point())
        controller = replace(base, orientation="level", tool_direction=TOOL_DOWN, level_direction=(0.0, 0.0, -1.0))
        motion = fs.patient_motion()
        obstacles = motion.at(0.0)
        run_s = duration if duration is not None else fs.run_duration(line)
    target = reference_speed() if reference is None else reference
    at_paper = initial_null_space_speed(robot, _params(controller, EscapeVelocity.name), obstacles, q0)
    v_matched = V_M * target / at_paper  # g, hence (I - J+J) g, is linear in v_m
    rows: list[dict[str, Any]] = []
    runs: list[tuple[str, float | None, float]] = [
        (EscapeVelocity.name, None, v_matched),
        (EscapeVelocity.name, None, V_M),
    ]
    runs += [(m, 1.0, V_M) for m in METHODS if m != EscapeVelocity.name]
    for method, gain, v_m in runs:
        if gain is not None:
            try:
                gain = equal_null_space_speed_gain(
                    robot, _params(controller, method, 1.0), obstacles, method, target, q0
                )
            except InvalidParameter:  # no gain to match (the barrier QP: no obstacle term in g)
                gain = None  # run at its own defaults
        params = _params(controller, method, gain, v_m)
        n = round(run_s / params.dt)
        sim = Simulation(robot, params, obstacles, line, q0=q0, record_capacity=n + 1)
        script = None if motion is None else ScriptedObstacles(motion)
        diverged, t0 = None, time.perf_counter()
        try:
            for _ in range(n):
                if script is not None:
                    sim.set_obstacles(script.at(sim.steps * params.dt))
                sim.step()
        except SimulationDiverged as exc:
            diverged = str(exc)
        spec = RunSpec(
            label=f"{robot.arm} {scene} {method}",
            scene=scene,
            method=method,  # type: ignore[arg-type]
            controller=controller,
            speed=line.speed,
            geometry="fitted",
        )
        summary = run_summary(spec, sim, run_s, time.perf_counter() - t0, diverged)
        matched = (method != EscapeVelocity.name and gain is not None) or (method == EscapeVelocity.name and v_m != V_M)
        label = method if matched else f"{method} ({'paper v_m' if method == EscapeVelocity.name else 'its defaults'})"
        rows.append({"label": label, **_row(robot, scene, summary, sim), "matched": matched})
    return rows


def _row(robot: RobotModel, scene: str, s: dict[str, Any], sim: Simulation) -> dict[str, Any]:
    """The figures of the table, read from a run's summary and recorder."""
    rec = sim.recorder
    t, err_mm = rec.view("t"), rec.view("error") * 1000.0
    dist_mm = rec.view("distance") * 1000.0
    after = t >= 0.5
    k_t, k_l, _ = np.unravel_index(int(np.argmin(dist_mm)), dist_mm.shape)
    return {
        "arm": robot.arm,
        "scene": scene,
        "method": s["method"],
        "v_m": s["v_m"],
        "gain": s["gain"],
        "initial_null_space_speed": s["initial_null_space_speed"],
        "max_tracking_error_mm": round(float(err_mm.max()), 4),
        "max_tracking_error_after_0_5s_mm": round(float(err_mm[after].max()), 4) if after.any() else None,
        "min_clearance_mm": round(float(dist_mm.min()), 2),
        "initial_clearance_mm": round(float(dist_mm[0].min()), 2),
        "closest": {"link": robot.collision.groups[k_l], "t_s": round(float(t[k_t]), 3)},
        "collisions": s["collision"],
        "self_collisions": s["self_collisions"],
        "max_joint_speed_ratio": s["max_joint_speed_ratio"],
        "max_torque_ratio": s["max_torque_ratio"],
        "joint_limit_steps": s["joint_limit_steps"],
        "max_torque_step_Nm": s["max_torque_step_Nm"],
        "max_orientation_error_deg": s.get("max_orientation_error_deg"),
        "diverged": s["diverged"],
        "primitives": len(robot.collision),
        "self_pairs": len(robot.collision.self_pairs),
    }


def markdown(rows: list[dict[str, Any]]) -> str:
    """The runs as the Markdown table of ``docs/RESULTS.md`` ("Other arms")."""
    lines = [
        "| arm | scene | method | v_m [m/s] / gain | clearance: start, least [mm] (link) | tracking error after 0.5 s [mm] "
        "| orientation [deg] | speed / limit | torque / limit | largest torque step [N·m] | self pairs touching "
        "| collision |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "skipped" in r:
            lines.append(
                f"| {r['arm']} | {r['scene']} | {r['method']} | not run: no gain to match (summary.json) |||||||||"
            )
            continue
        knob = f"{r['v_m']:.3g}" if r["v_m"] is not None else "defaults" if r["gain"] is None else f"{r['gain']:.4g}"
        ori = "" if r["max_orientation_error_deg"] is None else f"{r['max_orientation_error_deg']:.3f}"
        lines.append(
            f"| {r['arm']} | {r['scene']} | {r['label']} | {knob} | {r['initial_clearance_mm']:.1f}, "
            f"{r['min_clearance_mm']:.1f} ({r['closest']['link']}) | {r['max_tracking_error_after_0_5s_mm']:.3f} | {ori} "
            f"| {r['max_joint_speed_ratio']:.3f} | {r['max_torque_ratio']:.3f} | {r['max_torque_step_Nm']:.2f} "
            f"| {r['self_collisions']} | {'yes' if r['collisions'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], path: Path) -> None:
    """Least clearance and largest tracking error of every run, per arm and scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = sorted({(r["arm"], r["scene"]) for r in rows})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    labels = list(dict.fromkeys(r["label"] for r in rows if "skipped" not in r))
    width = 0.8 / len(labels)
    for k, label in enumerate(labels):
        sel = [next(r for r in rows if (r["arm"], r["scene"]) == g and r.get("label") == label) for g in groups]
        x = np.arange(len(groups)) + k * width
        axes[0].bar(x, [r["min_clearance_mm"] for r in sel], width, label=label)
        axes[1].bar(x, [r["max_tracking_error_after_0_5s_mm"] or 0.0 for r in sel], width, label=label)
    for ax, title in zip(
        axes, ("least clearance to the obstacles [mm]", "largest tracking error after 0.5 s [mm]"), strict=True
    ):
        ax.set_xticks(np.arange(len(groups)) + 0.4 - width / 2, [f"{a}\n{s}" for a, s in groups])
        ax.set_title(title)
    axes[1].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_scene_file(args: argparse.Namespace) -> int:
    """``lwa4-avoid run scene PATH [--robot NAME] [--duration S] [--out DIR]``: one scene file on
    its arm (``--robot`` overrides the file's), ``summary.json`` and ``series.csv`` in ``--out``
    (default ``out/scene-<name>``)."""
    from robot import api, scene_file

    if args.path is None:
        raise InvalidParameter("run scene needs the scene file: lwa4-avoid run scene PATH.json")
    scene = scene_file.load(args.path)
    name = scene.robot if str(args.robot) == "lwa4" else str(args.robot)
    result = api.run(api.load_robot(name), scene, args.duration)
    out = args.out or Path("out") / f"scene-{Path(args.path).stem}"
    out.mkdir(parents=True, exist_ok=True)
    cols = result.columns()
    err = cols["error"] * 1000.0
    clearance = result.arrays["link_min"].min() * 1000.0 if result.arrays["link_min"].size else None
    summary = {
        "command": f"lwa4-avoid run scene {args.path}",
        "scene": scene_file.to_dict(scene),
        "robot": name,
        **result.summary,
        "max_tracking_error_mm": round(float(err.max()), 4) if err.size else None,
        "min_clearance_mm": None if clearance is None else round(float(clearance), 3),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    every = max(1, len(cols["t"]) // 2000)
    header = ",".join(cols)
    rows = np.column_stack(list(cols.values()))[::every]
    np.savetxt(out / "series.csv", rows, delimiter=",", header=header, comments="", fmt="%.9g")
    print(json.dumps({k: summary[k] for k in ("robot", "steps", "collisions", "diverged", "max_tracking_error_mm",
                                               "min_clearance_mm")}))  # fmt: skip
    return 0


def main(args: argparse.Namespace) -> int:
    """``lwa4-avoid run arms [--robot NAME] [--out DIR] [--duration S]``."""
    if args.experiment == "scene":
        return run_scene_file(args)
    names = ("lwa4", *ARMS) if str(args.robot) == "lwa4" else (str(args.robot),)
    out = args.out or Path("docs/results-arms")
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    ref = reference_speed()
    for name in names:
        rows += run_scene(arms.load_arm(name), "benchmark", args.duration, ref)
        if name != "lwa4":  # the LWA4's feeding scene, with its spoon, is `run feeding`
            rows += run_scene(arms.load_arm(name, tool_offset=FEED_TOOL_OFFSET), "feeding", args.duration, ref)
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "command": f"lwa4-avoid run arms{'' if str(args.robot) == 'lwa4' else ' --robot ' + str(args.robot)}",
        "readings": __doc__,
        "reference_null_space_speed": round(ref, 6),
        "duration_s": args.duration,
        "v_m": V_M,
        "lambda": LAMBDA,
        "speed": SPEED,
        "feeding_speed": FEED_SPEED,
        "wall_s": round(time.perf_counter() - t0, 1),
        "runs": rows,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    figure(rows, out / "arms.png")
    (out / "table.md").write_text(markdown(rows))
    for r in rows:
        if "skipped" in r:
            print(f"{r['arm']:6s} {r['scene']:9s} {r['method']:22s} skipped: {r['skipped']}")
            continue
        print(
            f"{r['arm']:6s} {r['scene']:9s} {r['label']:28s} err {r['max_tracking_error_after_0_5s_mm']} mm "
            f"clear {r['min_clearance_mm']} mm speed {r['max_joint_speed_ratio']} coll {r['collisions']}"
        )
    return 0
