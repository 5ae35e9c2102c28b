"""``moving-obstacle``: obstacles that move, reaching the simulation raw or through the feed.

Two parts, both on the full arm with the paper's gains (Kp = Kv = 200, K_N = 170):

* **step** -- the section 6.2 run (line task, obstacle (0, -0.06, 0.6) m, escape velocity
  v_m = 20 m/s at the first lambda, 1 m by default) three times: with the obstacle still
  (``step-none``); displaced by 7 mm along +y in one update at t = 3 s, reaching the
  simulation as it is (``step-raw``); and the same update through the smoothing feed of
  :class:`robot.motion.ObstacleFeed` that the server uses (``step-smoothed``). Gdot of
  Eq. (13) is g's backward difference over one step, so the raw jump is a torque spike;
  ``max_torque_step_Nm`` of each run measures it.
* **approach** -- the tip held where it is at q0, a point obstacle coming at the forearm at
  0.2 m/s along -y from (0.276, 0.30, 0.677) m, from t = 0.5 s until it stops on the forearm's
  axis at q0 (0.276, 0, 0.677) m at t = 2 s: an arm that does not avoid it is hit
  (``approach-no-avoidance``, v_m = 0). The escape velocity at v_m = 20 m/s for each lambda
  (1 m and 0.1 m by default) and the baselines, each at the gain of the paper runs' rule
  (the section 6.2 scene's initial null-space speed of the escape velocity at lambda = 1 m,
  :func:`robot.matching.equal_null_space_speed_gain`).

With ``--duration`` shorter than :data:`STEP_TIME` + :data:`AFTER_STEP`, the update happens
halfway through the run instead (``run all --duration 0.3`` still makes the jump).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from app.experiments.paper import benchmark_params, benchmark_spec
from app.experiments.results import Experiment, FloatArray
from app.experiments.runner import run_batch
from app.experiments.specs import (
    APPROACH_END,
    APPROACH_SPEED,
    APPROACH_START,
    BENCHMARK_OBSTACLES,
    PAPER_LAMBDA,
    PRESETS,
    Options,
    RunSpec,
    single,
)
from robot.motion import ConstantApproach, ObstacleMotion, ScriptedObstacles, Smoothing, Step
from robot.objectives import EscapeVelocity

STEP_TIME = 3.0
"""Time of the one-update displacement [s] (the issue's t = 3 s: after the configuration change)."""
STEP_DISPLACEMENT = (0.0, 0.007, 0.0)
"""The displacement [m]: 7 mm along +y (toward the arm's plane y = 0)."""
AFTER_STEP = 0.5
"""Simulated time kept after the update at least, else the update moves to mid-run [s]."""
DETAIL_BEFORE, DETAIL_AFTER = 0.05, 0.35
"""Window around the update whose torques are kept at every step [s]."""
APPROACH_T0 = 0.5
"""Time the approaching obstacle starts moving [s]."""
APPROACH_DURATION = 4.0
"""Length of the approach runs [s] (the obstacle stops at 2 s)."""
APPROACH = ConstantApproach(APPROACH_START, APPROACH_END, APPROACH_SPEED, APPROACH_T0)
"""The approaching obstacle's motion: it stops on the forearm's axis at :attr:`~ConstantApproach.t_end` = 2 s."""
FEEDS = ("none", "raw", "smoothed")
"""The step runs: the obstacle still, the update raw, the update through the feed."""
SMOOTHING = Smoothing()
"""The server's feed: 30 rad/s, 50 m/s^2 (:mod:`robot.motion`)."""


def step_time(duration: float | None) -> float:
    """When the update happens [s]: :data:`STEP_TIME`, or mid-run for a short ``--duration``."""
    if duration is None or duration >= STEP_TIME + AFTER_STEP:
        return STEP_TIME
    return round(duration / 2.0, 3)


def measured_lag(smoothing: Smoothing, dt: float, distance: float, t_max: float = 2.0) -> float:
    """Time the feed takes to cover 90 % of a ``distance`` [m] update, stepped at ``dt`` [s]."""
    script = ScriptedObstacles(ObstacleMotion((Step((0.0, 0.0, 0.0), (distance, 0.0, 0.0), dt),), (), smoothing))
    for k in range(round(t_max / dt)):
        if script.at(k * dt).centres[0, 0] >= 0.9 * distance:
            return (k - 1) * dt  # the update reached the feed at step 1
    return float("nan")


def torque_step_after(t: FloatArray, tau: FloatArray, t_from: float) -> float:
    """Largest one-step change of any joint torque into a step at or after ``t_from`` [N·m].

    Args:
        t: Times of consecutive steps ``(n,)`` [s].
        tau: Their torques ``(n, nv)`` [N·m].
        t_from: Start of the counted interval [s].
    """
    later = t[1:] >= t_from - 1e-9
    return float(np.abs(np.diff(tau, axis=0))[later].max()) if later.any() else float("nan")


def step_specs(opts: Options, v_m: float, lam: float, speed: float) -> list[RunSpec]:
    """The three section 6.2 runs: still, raw 7 mm update, smoothed 7 mm update."""
    base = benchmark_spec(opts, "step-none", EscapeVelocity.name, v_m, lam, speed)
    t_step = step_time(opts.duration)
    start = BENCHMARK_OBSTACLES[0]
    detail = (t_step - DETAIL_BEFORE, t_step + DETAIL_AFTER)
    specs = [replace(base, detail=detail, extra=(("part", "step"), ("feed", "none"), ("step_time_s", t_step)))]
    for feed, smoothing in (("raw", None), ("smoothed", SMOOTHING)):
        motion = ObstacleMotion((Step(start, STEP_DISPLACEMENT, t_step),), (0.0,), smoothing, label=feed)
        extra = (("part", "step"), ("feed", feed), ("step_time_s", t_step), ("displacement_m", STEP_DISPLACEMENT))
        specs.append(replace(base, label=f"step-{feed}", obstacle_motion=motion, detail=detail, extra=extra))
    return specs


def as_approach(opts: Options, spec: RunSpec, label: str) -> RunSpec:
    """``spec`` (a 6.2 run) in the approach scene: the tip held, the obstacle driven at the forearm."""
    motion = ObstacleMotion((APPROACH,), (0.0,), label="approach")
    duration = APPROACH_DURATION if opts.duration is None else opts.duration
    extra = (("part", "approach"), ("feed", "raw"))
    return replace(spec, label=label, scene="approach", duration=duration, obstacle_motion=motion, extra=extra)


def approach_specs(opts: Options, methods: tuple[str, ...], v_m: float, lams: tuple[float, ...]) -> list[RunSpec]:
    """The approach runs: no avoidance, the escape velocity per lambda, the baselines."""

    def approach(spec: RunSpec, label: str) -> RunSpec:
        return as_approach(opts, spec, label)

    ev = EscapeVelocity.name
    specs = [approach(benchmark_spec(opts, "", ev, 0.0, PAPER_LAMBDA, 0.06), "approach-no-avoidance")]
    if ev in methods:
        specs += [approach(benchmark_spec(opts, "", ev, v_m, lam, 0.06), f"approach-ev-lambda-{lam:g}") for lam in lams]
    for m in methods:
        if m != ev:  # at the gain of the paper runs: the 6.2 scene's escape-velocity speed, lambda = 1 m
            specs.append(approach(benchmark_spec(opts, "", m, v_m, PAPER_LAMBDA, 0.06), f"approach-{m}"))
    return specs


def moving_obstacle(opts: Options) -> Experiment:
    """Both parts (module docstring); parameters read back from the runs."""
    preset = PRESETS["moving-obstacle"]
    v_m = float(single("vm", opts.vm, preset.v_m))
    lams = tuple(float(x) for x in (opts.lam or preset.length_scale))
    speed = float(single("speed", opts.speed, preset.speed))
    methods = opts.methods or preset.methods
    specs = step_specs(opts, v_m, lams[0], speed) + approach_specs(opts, methods, v_m, lams)
    results = run_batch(specs, opts.jobs, opts.progress, "moving")
    for r in results:
        if r.summary["part"] == "step":  # read from the run's own torques, every step of the window
            after = torque_step_after(r.series["t_detail"], r.series["tau_detail"], r.summary["step_time_s"])
            r.summary["max_torque_step_after_update_Nm"] = round(after, 4)
    by = {r.summary["label"]: r.summary for r in results}
    distance = float(np.linalg.norm(STEP_DISPLACEMENT))
    first = next(r.summary for r in results if r.summary["part"] == "approach")
    extra: dict[str, Any] = {
        "v_m": v_m,
        "lambda": lams,
        "speed": speed,
        "methods": list(methods),
        "step": {
            "time_s": by["step-raw"]["step_time_s"],
            "displacement_m": list(STEP_DISPLACEMENT),
            "max_torque_step_Nm": {k: by[f"step-{k}"]["max_torque_step_Nm"] for k in FEEDS},
            "max_torque_step_after_update_Nm": {k: by[f"step-{k}"]["max_torque_step_after_update_Nm"] for k in FEEDS},
        },
        "smoothing": {
            "bandwidth_rad_s": SMOOTHING.bandwidth,
            "max_acc_m_s2": SMOOTHING.max_acc,
            "max_speed_m_s": SMOOTHING.max_speed,
            "lag_90_small_step_s": SMOOTHING.rise_time(),
            "lag_90_s": SMOOTHING.rise_time(distance),
            "lag_90_measured_s": measured_lag(SMOOTHING, opts.dt, distance),
            "ramp_lag_s": SMOOTHING.ramp_lag,
        },
        "approach": {
            "start_m": list(APPROACH_START),
            "end_m": list(APPROACH_END),
            "speed_m_s": APPROACH_SPEED,
            "t0_s": APPROACH_T0,
            "arrival_s": APPROACH.t_end,
            "duration_s": first["duration_s"],
            "gains": {r.summary["method"]: r.summary["gain"] for r in results if r.summary["gain"] is not None},
            "min_clearance_mm": {
                r.summary["label"]: r.summary["min_clearance_mm"] for r in results if r.summary["part"] == "approach"
            },
        },
    }
    params = benchmark_params(opts, results, **extra)
    params.pop("obstacles_m")  # the runs' own (they move)
    return Experiment("moving-obstacle", params, results)
