"""The paper's section 6 experiments as presets: which runs each one makes, and their parameters.

* ``planar-two-obstacles`` -- section 6.1, Figs. 9-10.
* ``benchmark`` -- section 6.2, Figs. 11-15.
* ``sweep-vm`` -- Fig. 16.
* ``sweep-speed`` -- Fig. 17.

Each function takes the validated :class:`~app.experiments.specs.Options`, runs its batch and
returns an :class:`~app.experiments.results.Experiment` whose parameters are read back from
the runs (their summaries) and from the scene's model.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from typing import Any

from app.experiments.results import Experiment, RunResult
from app.experiments.runner import run_batch, scene_null_space_speed
from app.experiments.specs import (
    PLANAR_TASK_AXES,
    PRESETS,
    RUN_PAST_END,
    Options,
    RunSpec,
    make_run_objective,
    scene_obstacles,
    scene_robot,
    single,
)
from app.experiments.summary import model_params
from robot.errors import InvalidParameter
from robot.matching import BASELINES, equal_null_space_speed_gain
from robot.objectives import EscapeVelocity
from robot.sim import SimParams


def matched_spec(spec: RunSpec, method: str, target: float) -> RunSpec:
    """``spec`` with the baseline ``method`` at the gain of initial null-space speed ``target``
    (the QP method has no gain: its barrier parameters come from the table)."""
    if method not in BASELINES:
        return replace(spec, method=method)
    params = SimParams(
        controller=spec.controller, dt=spec.dt, joint_limits=spec.joint_limits, torque_limits=spec.torque_limits
    )
    robot, obstacles = scene_robot(spec.scene, spec.geometry), scene_obstacles(spec.scene)
    gain = equal_null_space_speed_gain(robot, params, obstacles, method, target)
    return replace(spec, method=method, gain=gain)


def benchmark_spec(opts: Options, label: str, method: str, v_m: float, lam: float, speed: float) -> RunSpec:
    """A section 6.2 run; a baseline starts at the escape velocity's initial null-space speed."""
    spec = RunSpec(
        label=label,
        scene="benchmark",
        method=EscapeVelocity.name,
        controller=opts.controller,
        dt=opts.dt,
        duration=opts.duration,
        v_m=v_m,
        length_scale=lam,
        speed=speed,
        joint_limits=opts.joint_limits,
        torque_limits=opts.torque_limits,
        geometry=opts.geometry,
    )
    if method == EscapeVelocity.name:
        return spec
    target = scene_null_space_speed("benchmark", opts.controller, make_run_objective(spec), opts.geometry)
    return matched_spec(spec, method, target)


def planar_spec(opts: Options, label: str, v_m: float, lam: float) -> RunSpec:
    """A section 6.1 escape-velocity run: the tip's x and z held, the options' reading."""
    return RunSpec(
        label,
        "planar",
        EscapeVelocity.name,
        replace(opts.controller, task_axes=PLANAR_TASK_AXES),
        opts.dt,
        opts.duration,
        v_m,
        lam,
        joint_limits=opts.joint_limits,
        torque_limits=opts.torque_limits,
        geometry=opts.geometry,
        csv_rate=50.0,
    )


def planar_two_obstacles(opts: Options) -> Experiment:
    """Section 6.1 (Figs. 9-10): every method at the escape-velocity method's initial null-space speed.

    The paper gives no gains for 6.1; the section 6.2 gains (Kp = Kv = 200, K_N = 170) are used.
    """
    preset = PRESETS["planar-two-obstacles"]
    v_m = float(single("vm", opts.vm, preset.v_m))
    lam = float(single("lambda", opts.lam, preset.length_scale))
    methods = opts.methods or preset.methods
    ev = planar_spec(opts, EscapeVelocity.name, v_m, lam)
    controller = ev.controller
    reference = make_run_objective(ev)
    target = scene_null_space_speed("planar", controller, reference, opts.geometry)
    specs = [ev if m == EscapeVelocity.name else replace(matched_spec(ev, m, target), label=m) for m in methods]
    results = run_batch(specs, opts.jobs, opts.progress, "6.1")
    runs = [r.summary for r in results]
    params = {
        **opts.params(),
        **model_params(scene_robot("planar", opts.geometry)),
        "controller": asdict(controller),
        "v_m": reference.v_m,  # type: ignore[attr-defined]
        "lambda": reference.length_scale,  # type: ignore[attr-defined]
        "methods": [r["method"] for r in runs],
        "obstacles_m": runs[0]["obstacles_m"],
        "duration": runs[0]["duration_s"],
        "matched_initial_null_space_speed": target,
        "gains": {r["method"]: r["gain"] for r in runs if r["gain"] is not None},
    }
    return Experiment("planar-two-obstacles", params, results)


def benchmark_params(opts: Options, results: list[RunResult], **extra: Any) -> dict[str, Any]:
    """Parameters of a section 6.2 experiment, read from its first run and the model."""
    first = results[0].summary
    line = first["trajectory"]
    return {
        **opts.params(),
        **model_params(scene_robot("benchmark", opts.geometry)),
        "obstacles_m": first["obstacles_m"],
        "line": {
            "start_m": line["start_m"],
            "direction": line["direction"],
            "length_m": line["length_m"],
            "ramp_s": line["ramp_s"],
        },
        "run_past_end_s": RUN_PAST_END if opts.duration is None else None,
        **extra,
    }


def benchmark(opts: Options) -> Experiment:
    """Section 6.2 (Figs. 11-15), and the same run with the other choice of N in Eq. (11)."""
    preset = PRESETS["benchmark"]
    method = str(single("method", opts.methods, preset.methods))
    v_m = float(single("vm", opts.vm, preset.v_m))
    lam = float(single("lambda", opts.lam, preset.length_scale))
    speed = float(single("speed", opts.speed, preset.speed))
    spec = benchmark_spec(opts, method, method, v_m, lam, speed)
    other = "full" if opts.controller.compensation == "gravity" else "gravity"
    alt = replace(spec, label=f"{method}_{other}", controller=replace(spec.controller, compensation=other))
    results = run_batch([spec, alt], opts.jobs, opts.progress, "6.2")
    first = results[0].summary
    extra = {"method": first["method"], "v_m": v_m, "lambda": lam, "speed": first["speed"]}
    return Experiment("benchmark", benchmark_params(opts, results, **extra), results)


def sweep_vm(opts: Options) -> Experiment:
    """Fig. 16: the benchmark for each v_m."""
    preset = PRESETS["sweep-vm"]
    if single("method", opts.methods, preset.methods) != EscapeVelocity.name:
        raise InvalidParameter("sweep-vm sweeps v_m of the escape-velocity method; --method must be escape-velocity")
    vms = opts.vm or preset.v_m
    lam = float(single("lambda", opts.lam, preset.length_scale))
    speed = float(single("speed", opts.speed, preset.speed))
    specs = [replace(benchmark_spec(opts, f"vm_{v:g}", EscapeVelocity.name, v, lam, speed), csv_rate=25.0) for v in vms]
    results = run_batch(specs, opts.jobs, opts.progress, "Fig. 16")
    runs = [r.summary for r in results]
    extra = {"v_m": [r["v_m"] for r in runs], "lambda": runs[0]["lambda"], "speed": runs[0]["speed"]}
    return Experiment("sweep-vm", benchmark_params(opts, results, **extra), results)


def sweep_speed(opts: Options) -> Experiment:
    """Fig. 17: the benchmark at each cruise speed, v_m = 5 m/s."""
    preset = PRESETS["sweep-speed"]
    method = str(single("method", opts.methods, preset.methods))
    v_m = float(single("vm", opts.vm, preset.v_m))
    lam = float(single("lambda", opts.lam, preset.length_scale))
    speeds = opts.speed or preset.speed
    specs = [replace(benchmark_spec(opts, f"speed_{s:g}", method, v_m, lam, s), csv_rate=25.0) for s in speeds]
    results = run_batch(specs, opts.jobs, opts.progress, "Fig. 17")
    runs = [r.summary for r in results]
    extra = {"method": runs[0]["method"], "v_m": v_m, "lambda": lam, "speed": [r["speed"] for r in runs]}
    return Experiment("sweep-speed", benchmark_params(opts, results, **extra), results)
