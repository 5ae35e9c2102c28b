"""``feeding``: the arm with a spoon feeds a seated patient (ours; the paper's motivating task).

The scene is :mod:`robot.patient` and :mod:`robot.feeding_scene`: a seated adult of ANSUR II
mean size as 22 spheres whose head nods and turns, a plate on the table, the spoon's bowl going from the plate to 15 mm
short of the lips and back (a looped line, 0.1 m/s cruise, 1 s ramps) kept level, two cycles.
The reading is the arm's own, whatever ``--reading`` says: its limits ranked above the
avoidance, the geometry fitted to the drawn arm with the spoon's capsules and self pairs.

Runs, each from :data:`robot.feeding_scene.FEEDING_Q0_DEG` at rest:

* ``no-avoidance`` -- the escape velocity at v_m = 0: how close the task alone brings the arm;
* ``ev-lambda-<lambda>`` -- the escape velocity for each lambda (1 m and 0.1 m by default), its
  v_m chosen so that the run starts at the section 6.2 run's initial null-space speed
  ``||(I - J+J) g||`` (1.0 rad/s, measured on the 6.2 scene; ``--vm`` sets one v_m for all);
* the baselines (reciprocal, min-distance, squared-distance) at the paper runs' rule, equal
  initial null-space speed (:func:`robot.matching.equal_null_space_speed_gain`) with the first
  escape-velocity run, so every avoiding run starts at the same speed;
* ``ev-lambda-1-paper-vm`` -- the paper's v_m = 20 m/s at lambda = 1 m, once (not with ``--vm``):
  what the paper's gain does with 22 spheres around the arm.

Each run's summary adds to :func:`app.experiments.summary.run_summary` the issue's figures:
``max_tracking_error_mm``, ``max_orientation_error_deg`` (and both after the start
transient, :data:`TRANSIENT_S`), ``patient_clearance_mm`` (least, per link, per body part),
``collisions`` (new contacts counted by the plant), ``self_collisions`` and the rest of
``Simulation.limit_report()``, and whether the targets (5 mm, 2 deg) are met. Its
``distance_mm`` is per link to the patient as a whole (``{link: {"patient": ...}}``), and so
are the CSV's distance columns.
"""

from __future__ import annotations

import math
import multiprocessing
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, replace
from typing import Any

import numpy as np
from tqdm import tqdm

from app.experiments.results import Experiment, RunResult
from app.experiments.runner import scene_null_space_speed
from app.experiments.specs import (
    PAPER_LAMBDA,
    PAPER_V_M,
    PRESETS,
    Geometry,
    Options,
    RunSpec,
    make_run_objective,
    scene_robot,
    single,
)
from app.experiments.summary import model_params, run_summary, time_series
from robot import controller as ctl
from robot import feeding_scene as fs
from robot import patient as pt
from robot.errors import SimulationDiverged
from robot.matching import BASELINES, equal_null_space_speed_gain, initial_null_space_speed
from robot.model import RobotModel
from robot.motion import ScriptedObstacles
from robot.objectives import EscapeVelocity
from robot.sim import SimParams, Simulation

TRANSIENT_S = 0.5
"""Start transient left out of the "after the transient" figures [s] (the bowl starts at rest on
the line's start, so there is little of one: the null-space motion starting up)."""
TRACKING_TARGET_MM = 5.0
"""The issue's target: the spoon tracks within 5 mm..."""
ORIENTATION_TARGET_DEG = 2.0
"""...with the bowl's normal within 2 deg of vertical."""
CSV_RATE = 50.0
"""Rate of the stored time series [Hz] (22 s runs, 9 link columns to the patient)."""
GEOMETRY: Geometry = "fitted"
"""The arm's geometry in this scene: fitted to the drawn arm, the spoon's capsules added."""


def feeding_robot(geometry: Geometry = GEOMETRY) -> RobotModel:
    """The arm with the spoon (the scene's model, loaded once per process)."""
    return scene_robot("feeding", geometry)


def reference_speed(opts: Options) -> float:
    """The section 6.2 run's initial null-space speed [rad/s]: v_m = 20 m/s, lambda = 1 m, one
    point obstacle, the paper's reading, the options' gains."""
    base = ctl.ControllerParams(kp=opts.controller.kp, kv=opts.controller.kv, kn=opts.controller.kn)
    return scene_null_space_speed("benchmark", base, EscapeVelocity(v_m=PAPER_V_M, length_scale=PAPER_LAMBDA))


def _sim_params(spec: RunSpec) -> SimParams:
    return SimParams(
        controller=spec.controller,
        objective=make_run_objective(spec),
        dt=spec.dt,
        joint_limits=spec.joint_limits,
        torque_limits=spec.torque_limits,
    )


def start_speed(spec: RunSpec) -> float:
    """Initial null-space speed of a feeding spec at the scene's q0 [rad/s]."""
    motion = spec.obstacle_motion
    assert motion is not None
    return initial_null_space_speed(feeding_robot(spec.geometry), _sim_params(spec), motion.at(0.0), fs.feeding_q0())


def feeding_spec(opts: Options, label: str, v_m: float, lam: float, speed: float) -> RunSpec:
    """An escape-velocity feeding run (the scene's controller on the options' gains)."""
    return RunSpec(
        label=label,
        scene="feeding",
        method=EscapeVelocity.name,
        controller=fs.controller(opts.controller),
        dt=opts.dt,
        duration=opts.duration,
        v_m=v_m,
        length_scale=lam,
        speed=speed,
        joint_limits=opts.joint_limits,
        torque_limits=opts.torque_limits,
        geometry=GEOMETRY,
        csv_rate=CSV_RATE,
        obstacle_motion=fs.patient_motion(),
        extra=(("part", "feeding"),),
    )


def matched_v_m(spec: RunSpec, target: float) -> RunSpec:
    """``spec`` (escape velocity) with the v_m whose initial null-space speed is ``target``
    (g is linear in v_m, Eq. 18: one evaluation at the spec's v_m scales)."""
    at = start_speed(replace(spec, v_m=PAPER_V_M))
    return replace(spec, v_m=PAPER_V_M * target / at)


def matched_gain(spec: RunSpec, method: str, target: float) -> RunSpec:
    """``spec`` with the baseline ``method`` at the gain of initial null-space speed ``target``
    (the QP method has no gain: its barrier parameters come from the table)."""
    if method not in BASELINES:
        return replace(spec, label=method, method=method)
    motion = spec.obstacle_motion
    assert motion is not None
    gain = equal_null_space_speed_gain(
        feeding_robot(spec.geometry), _sim_params(spec), motion.at(0.0), method, target, fs.feeding_q0()
    )
    return replace(spec, label=method, method=method, gain=gain)


def build(spec: RunSpec) -> tuple[Simulation, float]:
    """The simulation of a feeding spec at rest at the scene's q0, recording every step, and its duration [s]."""
    line = fs.feeding_line(spec.speed)
    duration = spec.duration if spec.duration is not None else fs.run_duration(line)
    motion = spec.obstacle_motion
    assert motion is not None
    sim = Simulation(
        feeding_robot(spec.geometry),
        _sim_params(spec),
        motion.at(0.0),
        line,
        q0=fs.feeding_q0(),
        record_capacity=max(round(duration / spec.dt), 1) + 1,
    )
    return sim, duration


def _max_after(values: np.ndarray, t: np.ndarray, t0: float) -> float | None:
    keep = t >= t0 - 1e-9
    return float(values[keep].max()) if keep.any() else None


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def feeding_summary(summary: dict[str, Any], sim: Simulation) -> dict[str, Any]:
    """The issue's figures added to a run's summary, read from its recorder at every step."""
    rec = sim.recorder
    t = rec.view("t")
    err_mm = rec.view("error") * 1000.0
    ori_deg = np.degrees(rec.view("orientation_error"))
    dist = rec.view("distance") * 1000.0  # (n, links, spheres)
    groups = sim.robot.collision.groups
    names = [s.name for s in pt.patient_spheres()]
    per_link = dist.min(axis=2) if len(t) else np.full((1, len(groups)), np.nan)
    summary["distance_mm"] = {
        g: {"patient": {"initial": _r(per_link[0, k]), "final": _r(per_link[-1, k]), "min": _r(per_link[:, k].min())}}
        for k, g in enumerate(groups)
    }
    least = float(per_link.min()) if len(t) else math.nan
    k_t, k_l, k_o = np.unravel_index(int(np.argmin(dist)), dist.shape) if len(t) else (0, 0, 0)
    arm = [k for k, g in enumerate(groups) if g != "spoon"]
    after_err = _max_after(err_mm, t, TRANSIENT_S)
    after_ori = _max_after(ori_deg, t, TRANSIENT_S)
    summary.pop("obstacles_m", None)  # the head moves; the scene is in the parameters
    summary.update(
        {
            "max_tracking_error_mm": _r(err_mm.max() if len(t) else None, 4),
            "max_tracking_error_after_transient_mm": _r(after_err, 4),
            "max_orientation_error_after_transient_deg": _r(after_ori, 4),
            "patient_clearance_mm": {
                "min": _r(least),
                "spoon": _r(per_link[:, groups.index("spoon")].min()),
                "arm": _r(per_link[:, arm].min()),
                "per_link": {g: _r(per_link[:, k].min()) for k, g in enumerate(groups)},
                "per_part": {n: _r(dist[:, :, j].min()) for j, n in enumerate(names)},
                "closest": {"link": groups[k_l], "part": names[k_o], "t_s": _r(t[k_t]) if len(t) else None},
            },
            "collisions": sim.collisions,
            "targets_met": {
                "tracking_5mm": after_err is not None and after_err < TRACKING_TARGET_MM,
                "orientation_2deg": after_ori is not None and after_ori < ORIENTATION_TARGET_DEG,
                "clear_of_patient": bool(least > 0.0),
            },
        }
    )
    return summary


def feeding_series(spec: RunSpec, sim: Simulation) -> tuple[dict[str, Any], list[str]]:
    """The run's time series, distances per link to the patient (the nearest sphere), and the
    orientation error [deg] for the figure."""
    series, columns = time_series(spec, sim)
    rec = sim.recorder
    every = max(round(1.0 / (spec.csv_rate * sim.params.dt)), 1)
    n = len(rec)
    rows = np.arange(0, n, every)
    if n and rows[-1] != n - 1:
        rows = np.append(rows, n - 1)
    series["distance_mm"] = rec.view("distance")[rows].min(axis=2, keepdims=True) * 1000.0
    series["orientation_deg"] = np.degrees(rec.view("orientation_error")[rows])
    keep = [c for c in columns if not c.startswith("d_")]
    return series, keep + [f"d_{g}_patient_mm" for g in sim.robot.collision.groups]


def simulate_feeding(spec: RunSpec, progress: bool = False) -> RunResult:
    """One feeding run: the patient's spheres set before every step (raw, as scripted)."""
    sim, duration = build(spec)
    motion = spec.obstacle_motion
    assert motion is not None
    script = ScriptedObstacles(motion)
    n_steps = round(duration / spec.dt)
    diverged: str | None = None
    t0 = time.perf_counter()
    bar = tqdm(total=n_steps, desc=spec.label, unit="step", disable=not progress, leave=False, file=sys.stderr)
    try:
        for k in range(n_steps):
            sim.set_obstacles(script.at(sim.steps * spec.dt))
            sim.step()
            if k % 500 == 499:
                bar.update(500)
    except SimulationDiverged as exc:
        diverged = str(exc)
    finally:
        bar.close()
    summary = run_summary(spec, sim, duration, time.perf_counter() - t0, diverged)
    series, columns = feeding_series(spec, sim)
    return RunResult(summary=feeding_summary(summary, sim), series=series, columns=columns)


def run_feeding(specs: Sequence[RunSpec], jobs: int, progress: bool) -> list[RunResult]:
    """The specs in a process pool when ``jobs > 1`` (results in order), else one by one."""
    if jobs <= 1 or len(specs) == 1:
        return [simulate_feeding(s, progress and len(specs) == 1) for s in specs]
    out: list[RunResult | None] = [None] * len(specs)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(jobs, len(specs)), mp_context=ctx) as pool:
        futures = {pool.submit(simulate_feeding, s): i for i, s in enumerate(specs)}
        for fut in tqdm(as_completed(futures), total=len(specs), desc="feeding", disable=not progress, file=sys.stderr):
            out[futures[fut]] = fut.result()
    return [r for r in out if r is not None]


def table_rows(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """One row per run: what the results page tabulates."""
    rows = []
    for r in results:
        s = r.summary
        c = s["patient_clearance_mm"]
        rows.append(
            {
                "run": s["label"],
                "v_m": s["v_m"],
                "lambda": s["lambda"],
                "gain": s["gain"],
                "initial_null_space_speed": s["initial_null_space_speed"],
                "max_tracking_error_mm": s["max_tracking_error_mm"],
                "max_orientation_error_deg": s["max_orientation_error_deg"],
                "clearance_min_mm": c["min"],
                "clearance_spoon_mm": c["spoon"],
                "clearance_arm_mm": c["arm"],
                "collisions": s["collisions"],
                "self_collisions": s["self_collisions"],
                "task_scaled_steps": s["task_scaled_steps"],
                "max_joint_speed_ratio": s["max_joint_speed_ratio"],
                "q6_range_deg": s["q_range_deg"]["q6"],
                "targets_met": all(s["targets_met"].values()),
            }
        )
    return rows


def feeding(opts: Options) -> Experiment:
    """Every run of the module docstring; parameters read back from the runs and the scene."""
    preset = PRESETS["feeding"]
    lams = tuple(float(x) for x in (opts.lam or preset.length_scale))
    speed = float(single("speed", opts.speed, preset.speed))
    methods = opts.methods or preset.methods
    target = reference_speed(opts)
    ev = EscapeVelocity.name
    first = feeding_spec(opts, "", 0.0, lams[0], speed)
    if opts.vm is None:
        first = matched_v_m(replace(first, label=f"ev-lambda-{lams[0]:g}"), target)
    else:
        first = replace(first, label=f"ev-lambda-{lams[0]:g}", v_m=float(single("vm", opts.vm, preset.v_m)))
    specs = [replace(first, label="no-avoidance", v_m=0.0, length_scale=PAPER_LAMBDA)]
    if ev in methods:
        specs.append(first)
        for lam in lams[1:]:
            spec = replace(first, label=f"ev-lambda-{lam:g}", length_scale=lam)
            specs.append(matched_v_m(spec, target) if opts.vm is None else spec)
    base_speed = start_speed(first)
    specs += [matched_gain(first, m, base_speed) for m in methods if m != ev]
    if ev in methods and opts.vm is None and PAPER_LAMBDA in lams:
        specs.append(replace(first, label="ev-lambda-1-paper-vm", v_m=PAPER_V_M, length_scale=PAPER_LAMBDA))
    results = run_feeding(specs, opts.jobs, opts.progress)
    line = fs.feeding_line(speed)
    params = {
        **opts.params(),
        "controller": asdict(first.controller),
        "reading": "arm (limits on, fitted geometry with the spoon), whatever --reading says",
        "limit_avoidance": first.controller.limits,
        "geometry": GEOMETRY,
        **model_params(feeding_robot(GEOMETRY)),
        "tool": "spoon",
        "q0_deg": list(fs.FEEDING_Q0_DEG),
        "reference_null_space_speed": target,
        "v_m_rule": "matched to the 6.2 run's initial null-space speed" if opts.vm is None else "--vm",
        "gain_rule": "equal initial null-space speed with " + first.label,
        "line": {
            "start_m": list(line.start),
            "end_m": pt.mouth_point().tolist(),
            "length_m": line.length,
            "speed_m_s": line.speed,
            "ramp_s": line.ramp,
            "one_way_s": line.duration,
            "cycles": fs.CYCLES if opts.duration is None else None,
        },
        "patient": {
            "source": pt.SOURCE,
            "anthropometry_m": {k: v for k, (v, _) in pt.ANTHROPOMETRY.items()},
            "spheres": [
                {"name": s.name, "centre_m": list(s.centre), "radius_m": s.radius} for s in pt.patient_spheres()
            ],
            "lips_m": pt.lips().tolist(),
            "mouth_point_m": pt.mouth_point().tolist(),
            "mouth_gap_m": pt.MOUTH_GAP,
            "neck_pivot_m": pt.neck_pivot().tolist(),
            "nod": asdict(pt.NOD),
            "turn": asdict(pt.TURN),
        },
        "plate": {"centre_m": list(pt.PLATE_CENTRE), "radius_m": pt.PLATE_RADIUS, "obstacle": False},
        "transient_s": TRANSIENT_S,
        "targets": {"tracking_mm": TRACKING_TARGET_MM, "orientation_deg": ORIENTATION_TARGET_DEG},
    }
    return Experiment("feeding", params, results, {"table": table_rows(results)})
