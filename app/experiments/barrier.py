"""``barrier-qp``: the escape velocity beside the control-barrier QP on every scene, and a scene
where safety and the task conflict.

Five scenes, each run once with the escape velocity (the paper's law, Eq. 17-18) and once with
``cbf-qp`` (:mod:`robot.qp`), under the same options and reading (``--reading arm`` is the
fair one: the QP always keeps the arm's limits, the escape velocity keeps them only with the
limits on):

* ``6.1``: the planar two-obstacle scene, the tip held (section 6.1);
* ``6.2``: the benchmark line past the point obstacle (section 6.2);
* ``approach``: an obstacle driven at the forearm while the tip holds (:mod:`app.experiments.moving`);
* ``feeding``: the spoon to the patient's mouth (:mod:`app.experiments.feeding`);
* ``conflict`` (ours): the 6.2 line, and a sphere that crosses the tip's own path at the moment
  the tip gets there (:data:`CONFLICT`). No self-motion can keep the tip's link clear of it while
  the tip stays on its path: the QP keeps its clearance and gives up tracking until the sphere
  has passed; the escape velocity keeps tracking and lets the sphere through the link.

The escape velocity runs at the paper's v_m = 20 m/s and lambda = 1 m (in the feeding scene at
the v_m matched to the 6.2 run's initial null-space speed, as :mod:`app.experiments.feeding`
does); the QP at the parameter table's values. Every number in the table is read from the runs.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from typing import Any

import numpy as np

from app.experiments.feeding import feeding_spec, matched_v_m, reference_speed, run_feeding
from app.experiments.moving import as_approach
from app.experiments.paper import benchmark_spec, planar_spec
from app.experiments.results import Experiment, RunResult
from app.experiments.runner import run_batch
from app.experiments.specs import (
    FEEDING_SPEED,
    PAPER_LAMBDA,
    PAPER_SPEED,
    PAPER_V_M,
    Options,
    RunSpec,
)
from robot.motion import ConstantApproach, ObstacleMotion
from robot.objectives import BarrierQp, EscapeVelocity

EV, QP = EscapeVelocity.name, BarrierQp.name
METHODS = (EV, QP)
"""The two methods of every scene."""
SCENES = ("6.1", "6.2", "approach", "feeding", "conflict")
"""The scenes, in the order of the table and the figures."""
CONFLICT_RADIUS = 0.04
"""Radius of the crossing sphere [m]."""
CONFLICT_SPEED = 0.1
"""Its speed across the path [m/s]."""
CONFLICT_CROSS = (0.29, 0.0, 0.784)
"""Where it crosses the line (the line's middle, x = 0.49 - 0.20 m, at the tip's height) [m]."""
CONFLICT_T_CROSS = 3.8
"""When its centre crosses the line [s] (the tip reaches the line's middle at about 3.8 s)."""
CONFLICT_DURATION = 14.0
"""Length of the conflict runs [s]: the line ends at 7.7 s; the rest shows the recovery."""
CONFLICT_FROM_Y = -0.4
"""It starts this far to the side of the path, in y [m]."""
CONFLICT = ConstantApproach(
    (CONFLICT_CROSS[0], CONFLICT_FROM_Y, CONFLICT_CROSS[2]),
    (CONFLICT_CROSS[0], 0.4, CONFLICT_CROSS[2]),
    CONFLICT_SPEED,
    t0=CONFLICT_T_CROSS + CONFLICT_FROM_Y / CONFLICT_SPEED,
    stop=False,
)
"""The conflict scene's sphere: at rest until ``t0``, then across the path in +y at 0.1 m/s."""


def _pair(spec: RunSpec, scene: str) -> list[RunSpec]:
    """``spec`` (an escape-velocity run) and the same run with the QP, labelled by scene."""
    extra = (*spec.extra, ("qp_scene", scene))
    ev = replace(spec, label=f"{scene}-{EV}", extra=extra)
    return [ev, replace(ev, label=f"{scene}-{QP}", method=QP)]


def scene_specs(opts: Options) -> dict[str, list[RunSpec]]:
    """The two runs of every scene (the feeding ones run through the feeding scene's own loop)."""
    lam = PAPER_LAMBDA
    planar = planar_spec(opts, "", PAPER_V_M, lam)
    line = benchmark_spec(opts, "", EV, PAPER_V_M, lam, PAPER_SPEED)
    moving = as_approach(opts, line, "")
    conflict = replace(
        line,
        duration=CONFLICT_DURATION if opts.duration is None else opts.duration,
        obstacle_motion=ObstacleMotion((CONFLICT,), (CONFLICT_RADIUS,), label="conflict"),
        extra=(("part", "conflict"),),
    )
    feeding = feeding_spec(opts, "", PAPER_V_M, lam, FEEDING_SPEED)
    if opts.vm is None:
        feeding = matched_v_m(feeding, reference_speed(opts))
    return {
        "6.1": _pair(planar, "6.1"),
        "6.2": _pair(line, "6.2"),
        "approach": _pair(moving, "approach"),
        "feeding": _pair(feeding, "feeding"),
        "conflict": _pair(conflict, "conflict"),
    }


def _clearance_mm(r: RunResult) -> np.ndarray:
    """The smallest link-obstacle distance at every stored sample [mm]."""
    d = r.series["distance_mm"]
    return d.reshape(len(d), -1).min(axis=1)


def row(scene: str, r: RunResult) -> dict[str, Any]:
    """One line of the comparison table, read from the run."""
    s = r.summary
    err = r.series["error_mm"]
    clear = _clearance_mm(r)
    t = r.series["t"]
    worst = int(np.argmax(err)) if len(err) else 0
    out: dict[str, Any] = {
        "scene": scene,
        "method": s["method"],
        "max_error_mm": round(float(err.max()), 3) if len(err) else None,
        "t_max_error_s": round(float(t[worst]), 3) if len(t) else None,
        "final_error_mm": round(float(err[-1]), 3) if len(err) else None,
        "min_clearance_mm": round(float(clear.min()), 3) if len(clear) else None,
        "collision": s["collision"],
        "joint_limit_steps": s["joint_limit_steps"],
        "max_joint_speed_ratio": s["max_joint_speed_ratio"],
        "max_torque_ratio": s["max_torque_ratio"],
        "diverged": s["diverged"],
    }
    for key in ("qp_slack_steps", "qp_failed_steps", "qp_max_slack", "qp_min_clearance_mm", "qp_max_shortfall_mm"):
        if key in s:
            out[key] = s[key]
    return out


def barrier_qp(opts: Options) -> Experiment:
    """Every scene with both methods (module docstring); the table and parameters from the runs."""
    specs = scene_specs(opts)
    results: list[RunResult] = []
    scenes: list[str] = []
    for scene, pair in specs.items():
        got = (
            run_feeding(pair, opts.jobs, opts.progress)
            if scene == "feeding"
            else run_batch(pair, opts.jobs, False, scene)
        )
        results += got
        scenes += [scene] * len(got)
    qp = BarrierQp()
    params = {
        **opts.params(),
        "methods": list(METHODS),
        "scenes": list(SCENES),
        "barrier": asdict(qp),
        "escape_velocity": {"v_m": PAPER_V_M, "lambda": PAPER_LAMBDA, "feeding": "v_m matched to the 6.2 run"},
        "conflict": {
            "sphere_radius_m": CONFLICT_RADIUS,
            "speed_m_s": CONFLICT_SPEED,
            "crosses_at_m": list(CONFLICT_CROSS),
            "crosses_at_s": CONFLICT_T_CROSS,
        },
    }
    table = [row(scene, r) for scene, r in zip(scenes, results, strict=True)]
    return Experiment("barrier-qp", params, results, {"qp_table": table, "qp_d_safe_mm": qp.d_safe * 1000.0})
