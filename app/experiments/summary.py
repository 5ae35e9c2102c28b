"""Summaries of finished runs: the ``summary.json`` entries, the CSV time series, text tables.

Every value is read from the objects the simulation ran -- its recorder, its parameters, its
trajectory, its obstacles, its robot model and its clock -- never from a literal typed
beside it. Nothing here draws (figures live in :mod:`app.experiments.figures`).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from app.experiments.results import FloatArray, RunResult
from app.experiments.specs import AFTER_S, UPPER_ARM, RunSpec, reading_of
from robot import description as desc
from robot.model import RobotModel
from robot.objectives import BarrierQp, EscapeVelocity
from robot.sim import Simulation
from robot.trajectory import Hold, Line, Trajectory


def _r(x: float, nd: int = 4) -> float | None:
    """JSON-friendly rounding (NaN/inf become None)."""
    return round(float(x), nd) if math.isfinite(float(x)) else None


def trajectory_summary(trajectory: Trajectory) -> dict[str, Any]:
    """The fields of the trajectory a run followed (``kind`` ``line`` or ``hold``).

    A line gives ``start_m``, ``direction``, ``length_m``, ``speed`` [m/s], ``ramp_s``,
    ``t0_s``, ``peak_speed`` (the trapezoid's actual top speed [m/s]) and ``duration_s`` (its
    end); a hold gives ``point_m``.
    """
    if isinstance(trajectory, Line):
        return {
            "kind": "line",
            "start_m": list(trajectory.start),
            "direction": list(trajectory.direction),
            "length_m": trajectory.length,
            "speed": trajectory.speed,
            "ramp_s": trajectory.ramp,
            "t0_s": trajectory.t0,
            "peak_speed": line_peak_speed(trajectory),
            "duration_s": trajectory.duration,
        }
    if isinstance(trajectory, Hold):
        return {"kind": "hold", "point_m": list(trajectory.point)}
    return {"kind": type(trajectory).__name__}


def line_peak_speed(line: Line) -> float:
    """Top speed of the line's trapezoid [m/s]: the cruise speed, or lower if the ramps meet."""
    return min(line.speed, line.length / line.ramp) if line.ramp > 0 else line.speed


def model_params(robot: RobotModel) -> dict[str, Any]:
    """Facts of the model a scene ran, for ``summary.json``.

    ``q0_deg``: the full configuration the free joints start from and the locked ones stay at;
    ``tool_offset_m``: the tracked point's offset along z7 (the description the URDF is
    generated from); ``geometry`` (``paper`` or ``fitted``); for the paper's geometry
    ``capsule_radius_m``, the distance capsules' radius; for the fitted one ``primitives``
    (name: radius [m]) and ``self_pairs`` (how many); for a reduced model also
    ``locked_joints`` (1-based) and ``locked_q_deg`` (their angles).
    """
    q_deg = np.rad2deg(robot.locked_q)
    out: dict[str, Any] = {
        "q0_deg": [round(float(x), 9) for x in q_deg],
        "tool_offset_m": desc.TOOL_OFFSET,
        "geometry": robot.geometry,
    }
    if robot.geometry == "paper":
        out["capsule_radius_m"] = float(robot.capsule_model.geometryObjects[0].geometry.radius)
    else:
        out["primitives"] = {p.name: p.radius for p in robot.collision.primitives}
        out["self_pairs"] = len(robot.collision.self_pairs)
    locked = [j for j in range(len(robot.locked_q)) if j not in robot.active_joints]
    if locked:
        out["locked_joints"] = [j + 1 for j in locked]
        out["locked_q_deg"] = [round(float(q_deg[j]), 9) for j in locked]
    return out


def max_torque_step(tau: FloatArray, t: FloatArray, first: int = 2) -> tuple[float | None, float | None, int | None]:
    """Largest one-step change of any joint torque, ``max |tau_j[k] - tau_j[k-1]|`` over ``k >= first``.

    With ``first = 2`` (the default) the change out of the first row (taken at rest, ``k = 1``)
    is not counted either. With ``first = 1`` this is the plant's own figure
    (``Simulation.limit_report()["max_torque_step_Nm"]``, counted in the compiled step: every
    change between consecutive steps, the first step's torque, from rest, not being a change),
    which :func:`run_summary` reports and locates with it.

    Args:
        tau: Torques of consecutive steps ``(n, nv)`` [N·m], the first row the first step's.
        t: Their times ``(n,)`` [s].
        first: The first row ``k`` whose change from row ``k - 1`` counts (1 or more).

    Returns:
        ``(change [N·m], time of the later step [s], joint (1-based index into the columns))``,
        or Nones with fewer than ``first + 1`` rows.
    """
    if first < 1:
        raise ValueError(f"first must be at least 1, got {first}")
    if len(tau) < first + 1:
        return None, None, None
    d = np.abs(np.diff(tau[first - 1 :], axis=0))
    k, j = np.unravel_index(int(d.argmax()), d.shape)
    return float(d[k, j]), float(t[k + first]), int(j) + 1


def barrier_summary(objective: object) -> dict[str, float] | None:
    """The QP method's barrier parameters (None for the other methods)."""
    if not isinstance(objective, BarrierQp):
        return None
    return {
        "k1": objective.k1,
        "k2": objective.k2,
        "d_safe_m": objective.d_safe,
        "influence_m": objective.influence,
        "slack_weight": objective.slack_weight,
        "task_weight": objective.task_weight,
    }


def run_summary(
    spec: RunSpec, sim: Simulation, duration_s: float, wall_s: float, diverged: str | None
) -> dict[str, Any]:
    """One ``runs[]`` entry of ``summary.json``.

    Keys: ``method``, ``v_m`` [m/s] (null for baselines), ``lambda`` [m], ``speed`` [m/s]
    (0 for a hold), ``tracking_error_mm`` {``max``, ``after_4s_max``, ``settled_below_0_2_s``:
    time after which the error stays below 0.2 mm}, ``max_joint_speed`` [rad/s], ``max_e_N``
    [rad/s], ``collision``, ``wall_s``, ``distance_mm`` {role: {``obstacle_j``: {``initial``,
    ``final``, ``min``}}} (surface distances [mm]), plus ``label``, ``scene``, ``gain``,
    ``v_ref``, ``trajectory`` (:func:`trajectory_summary`), ``initial_null_space_speed`` (the
    recorded ``||e_N||`` of the first step, taken at rest: ``||(I - J+J) g||``),
    ``joint_limit_hit``, ``joints_at_limit``, ``q_range_deg``, ``line_peak_speed`` [m/s],
    ``torque_over_limit``, ``diverged``, ``duration_s`` (planned), ``simulated_s``,
    ``steps``, ``obstacles_m`` (at the end), ``min_clearance_mm`` (any link to any obstacle),
    ``max_torque_step_t_s`` and ``max_torque_step_joint`` (where the plant's
    ``max_torque_step_Nm`` happened, found in the recorded torques by :func:`max_torque_step`
    with ``first = 1``; null unless every step was recorded), ``max_orientation_error_deg``
    (null for a position-only task); the reading it ran (``reading``, ``limit_avoidance``,
    ``joint_limits``, ``torque_limits``, ``geometry``, ``self_pairs``, from the simulation's
    parameters and model, :func:`reading_summary`) and every field of
    ``Simulation.limit_report()`` (``joint_limit_steps``, ``max_limit_excursion_deg``,
    ``max_joint_speed_ratio``, ``max_torque_ratio``, ``task_scaled_steps``,
    ``null_space_limited_steps``, ``torque_over_steps``, ``max_torque_step_Nm``,
    ``self_collisions``).

    Args:
        spec: The spec the simulation was built from (label, scene, ``v_ref``, extras).
        sim: The simulation after its run.
        duration_s: The simulated time the run was planned for [s].
        wall_s: Wall time of the run [s].
        diverged: The divergence message, if the run stopped early.
    """
    rec = sim.recorder
    t = rec.view("t")
    err_mm = rec.view("error") * 1000.0
    v = rec.view("v")
    q = rec.view("q")
    tau = rec.view("tau")
    e_N = rec.view("e_N_norm")
    dist = rec.view("distance") * 1000.0  # (n, L, O)
    robot = sim.robot
    n_obs = len(sim.obstacles)
    distance_mm: dict[str, dict[str, dict[str, float | None]]] = {}
    for k, role in enumerate(robot.segment_roles):
        distance_mm[role] = {}
        for j in range(n_obs):
            col = dist[:, k, j] if len(t) else np.array([np.nan])
            distance_mm[role][f"obstacle_{j + 1}"] = {
                "initial": _r(col[0], 3),
                "final": _r(col[-1], 3),
                "min": _r(np.nanmin(col), 3),
            }
    model = robot.model
    lower, upper = model.lowerPositionLimit, model.upperPositionLimit
    out_of = (q < lower) | (q > upper) if len(t) else np.zeros((1, model.nv), dtype=bool)
    joint_numbers = [j + 1 for j in robot.active_joints]
    after = err_mm[t >= AFTER_S - 1e-9]
    above = np.nonzero(err_mm > 0.2)[0]  # the paper's 0.2 mm bound
    q_deg = np.rad2deg(q) if len(t) else np.zeros((1, model.nv))
    traj = sim.trajectory
    objective = sim.params.objective
    is_ev = objective.name == EscapeVelocity.name
    every_step = sim.record_every == 1 and rec.count == len(rec)  # consecutive steps, from the first
    _, dtau_t, dtau_j = max_torque_step(tau, t, first=1) if every_step else (None, None, None)
    orientation = sim.params.controller.orientation != "none"
    orientation_deg = np.rad2deg(rec.view("orientation_error")) if orientation and len(t) else None
    return {
        "label": spec.label,
        "scene": spec.scene,
        "method": objective.name,
        "v_m": _r(objective.v_m, 6) if is_ev else None,  # type: ignore[attr-defined]
        "lambda": objective.length_scale if is_ev else None,  # type: ignore[attr-defined]
        "v_ref": spec.v_ref,  # the objective may carry it as the equivalent v_m
        "gain": getattr(objective, "gain", None),
        "barrier": barrier_summary(objective),
        "speed": traj.speed if isinstance(traj, Line) else 0.0,
        "trajectory": trajectory_summary(traj),
        "compensation": sim.params.controller.compensation,
        "initial_null_space_speed": _r(e_N[0], 6) if len(t) else None,
        "tracking_error_mm": {
            "max": _r(err_mm.max(), 5) if len(t) else None,
            "t_max_s": _r(t[err_mm.argmax()], 3) if len(t) else None,
            "after_4s_max": _r(after.max(), 5) if len(after) else None,
            "settled_below_0_2_s": _r(t[above[-1] + 1], 3) if len(above) and above[-1] + 1 < len(t) else None,
        },
        "max_joint_speed": _r(np.abs(v).max(), 4) if len(t) else None,
        "max_joint_speed_t_s": _r(t[np.abs(v).max(axis=1).argmax()], 3) if len(t) else None,
        "max_e_N_after_0_5s": _r(e_N[t > 0.5].max(), 5) if (t > 0.5).any() else None,
        "max_e_N": _r(e_N.max(), 5) if len(t) else None,
        "collision": bool(sim.collisions > 0 or (len(t) and bool((dist <= 0.0).any()))),
        "joint_limit_hit": bool(out_of.any()),
        "joints_at_limit": [joint_numbers[i] for i in np.nonzero(out_of.any(axis=0))[0]],
        "q_range_deg": {
            f"q{j}": [_r(lo, 2), _r(hi, 2)]
            for j, lo, hi in zip(joint_numbers, q_deg.min(axis=0), q_deg.max(axis=0), strict=True)
        },
        "line_peak_speed": line_peak_speed(traj) if isinstance(traj, Line) else None,
        "torque_over_limit": bool(len(t) and (np.abs(tau) > model.effortLimit).any()),
        "max_torque_step_t_s": None if dtau_t is None else _r(dtau_t, 4),
        "max_torque_step_joint": None if dtau_j is None else joint_numbers[dtau_j - 1],
        "min_clearance_mm": _r(np.nanmin(dist), 3) if dist.size else None,
        "max_orientation_error_deg": None if orientation_deg is None else _r(orientation_deg.max(), 4),
        **reading_summary(sim),
        **sim.limit_report(),
        **sim.qp_report(),
        "diverged": diverged,
        "duration_s": _r(duration_s, 6),
        "simulated_s": _r(sim.t, 4),
        "steps": sim.steps,
        "wall_s": round(wall_s, 3),
        "obstacles_m": sim.obstacles.centres.tolist(),
        "distance_mm": distance_mm,
        **dict(spec.extra),
    }


def reading_summary(sim: Simulation) -> dict[str, Any]:
    """The reading a simulation ran, read from its parameters and its model.

    ``reading`` (``paper``, ``arm`` or ``custom``: :func:`~app.experiments.specs.reading_of`),
    ``limit_avoidance`` (the controller's ``limits``), ``joint_limits`` and ``torque_limits``
    (the plant's), ``geometry`` and ``self_pairs`` (the model's collision geometry and how many
    self-collision pairs it checks).
    """
    p = sim.params
    geometry = sim.robot.geometry
    return {
        "reading": reading_of(p.controller.limits, p.joint_limits, p.torque_limits, geometry),
        "limit_avoidance": p.controller.limits,
        "joint_limits": p.joint_limits,
        "torque_limits": p.torque_limits,
        "geometry": geometry,
        "self_pairs": len(sim.robot.collision.self_pairs),
    }


def time_series(spec: RunSpec, sim: Simulation) -> tuple[dict[str, FloatArray], list[str]]:
    """Recorded signals subsampled to ``spec.csv_rate`` (plus the last row), with CSV column names."""
    rec = sim.recorder
    every = max(round(1.0 / (spec.csv_rate * sim.params.dt)), 1)
    n = len(rec)
    sl = np.arange(0, n, every)
    if n and sl[-1] != n - 1:
        sl = np.append(sl, n - 1)  # always keep the final state
    joints = [j + 1 for j in sim.robot.active_joints]
    series = {
        "t": rec.view("t")[sl],
        "x": rec.view("x")[sl],
        "x_d": rec.view("x_d")[sl],
        "error_mm": rec.view("error")[sl] * 1000.0,
        "e_N": rec.view("e_N_norm")[sl],
        "q": rec.view("q")[sl],
        "v": rec.view("v")[sl],
        "distance_mm": rec.view("distance")[sl] * 1000.0,
        "tau": rec.view("tau")[sl],
    }
    if spec.detail is not None:
        t_all = rec.view("t")
        keep = (t_all >= spec.detail[0] - 1e-9) & (t_all <= spec.detail[1] + 1e-9)
        series["t_detail"] = t_all[keep]
        series["tau_detail"] = rec.view("tau")[keep]
    columns = (
        ["t_s", "x_m", "y_m", "z_m", "x_d_m", "y_d_m", "z_d_m", "error_mm", "e_N_rad_s"]
        + [f"q{j}_rad" for j in joints]
        + [f"v{j}_rad_s" for j in joints]
        + [f"d_{role}_obstacle_{o + 1}_mm" for role in sim.robot.segment_roles for o in range(len(sim.obstacles))]
    )
    return series, columns


def write_csv(path: Path, result: RunResult) -> None:
    """The run's time series as CSV (one row per stored sample)."""
    s = result.series
    n = len(s["t"])
    rows = np.column_stack(
        [s["t"], s["x"], s["x_d"], s["error_mm"], s["e_N"], s["q"], s["v"], s["distance_mm"].reshape(n, -1)]
    )
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(result.columns)
        for row in rows:
            w.writerow([f"{x:.6g}" for x in row])


def write_json(path: Path, data: dict[str, Any]) -> None:
    """``data`` as indented JSON (numpy scalars and arrays, paths converted)."""
    path.write_text(json.dumps(data, indent=1, default=_json_default) + "\n")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def table(summary: dict[str, Any]) -> str:
    """A compact text table of the runs: link two's clearances and the tracking figures."""
    head = f"{'run':34s} {'v_m':>9s} {'lambda':>7s} {'speed':>6s} {'d2 min':>8s} {'d2 final':>9s} "
    head += f"{'err max':>8s} {'err>4s':>8s} {'|v|max':>7s} {'v/lim':>6s} {'dtau':>6s} {'coll':>5s} {'lim':>4s} {'wall':>6s}"
    lines = [summary["experiment"], head]
    for r in summary["runs"]:
        obs = r["distance_mm"][UPPER_ARM]
        key = min(obs, key=lambda k: obs[k]["min"] if obs[k]["min"] is not None else math.inf)
        te = r["tracking_error_mm"]
        lines.append(
            f"{r['label'][:34]:34s} {_cell(r['v_m'], '9.3g')} {_cell(r['lambda'], '7.3g')} {_cell(r['speed'], '6.2f')} "
            f"{_cell(obs[key]['min'], '8.2f')} {_cell(obs[key]['final'], '9.2f')} {_cell(te['max'], '8.3f')} "
            f"{_cell(te['after_4s_max'], '8.3f')} {_cell(r['max_joint_speed'], '7.2f')} "
            f"{_cell(r.get('max_joint_speed_ratio'), '6.2f')} "
            f"{_cell(r.get('max_torque_step_Nm'), '6.2f')} "
            f"{('yes' if r['collision'] else 'no'):>5s} {('yes' if r['joint_limit_hit'] else 'no'):>4s} "
            f"{r['wall_s']:6.1f}" + (" DIVERGED" if r["diverged"] else "")
        )
    lines.append(
        "(d2: link two [mm] to its nearest obstacle; err [mm]; |v| [rad/s]; v/lim: peak joint speed over its "
        "limit; dtau: largest one-step torque change [N·m]; lim: joint position limit hit)"
    )
    return "\n".join(lines)


def _cell(x: Any, spec: str) -> str:
    """``x`` formatted by ``spec``, or a right-aligned ``-`` where there is no number."""
    if isinstance(x, int | float) and not isinstance(x, bool):
        return format(x, spec)
    return "-".rjust(int(spec.split(".")[0]))
