"""Section 6 experiments, reduced (short runs): the paper's qualitative claims, asserted with
numbers read back from each experiment's ``summary.json``, and the output contract."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose
from PIL import Image

from app import cli
from app.experiments.cli import options_of
from app.experiments.length_scale import critical_v_ref
from app.experiments.paper import benchmark_spec
from app.experiments.runner import build_simulation, simulate
from app.experiments.specs import Options, RunSpec, scene_robot
from app.experiments.summary import max_torque_step, run_summary
from robot.controller import ControllerParams
from robot.errors import InvalidParameter
from robot.objectives import EscapeVelocity, ReferencedEscapeVelocity
from robot.trajectory import Line

ROLES = ("base", "upper_arm", "forearm", "tool")
METHOD_NAMES = {"escape-velocity", "reciprocal", "min-distance", "squared-distance", "cbf-qp"}
FITTED_GROUPS = ("base_link", "base", "link_2", "upper_arm", "link_4", "forearm", "link_6", "tool")
"""Link groups of the geometry fitted to the drawn arm (``robot.model.load(geometry="fitted")``)."""
LIMIT_FIELDS = {
    "joint_limit_steps",
    "max_limit_excursion_deg",
    "max_joint_speed_ratio",
    "max_torque_ratio",
    "task_scaled_steps",
    "null_space_limited_steps",
    "torque_over_steps",
    "max_torque_step_Nm",
    "self_collisions",
}
"""Fields of ``Simulation.limit_report()``, every one in each run's summary."""


def run(tmp: Path, *argv: str, name: str | None = None) -> tuple[dict[str, Any], Path]:
    """``lwa4-avoid run *argv`` into ``tmp/<name>`` (default: the experiment's name)."""
    out = tmp / (name or argv[0])
    assert cli.main(["run", *argv, "--out", str(out), "--quiet"]) == 0
    return json.loads((out / "summary.json").read_text()), out


def parse_run(*argv: str) -> Options:
    """The validated options of ``lwa4-avoid run *argv``."""
    return options_of(cli.build_parser().parse_args(["run", *argv]))


@pytest.fixture(scope="module")
def tmp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("experiments")


@pytest.fixture(scope="module")
def planar(tmp: Path) -> tuple[dict[str, Any], Path]:
    return run(tmp, "planar-two-obstacles", "--duration", "3", "--jobs", "1")


@pytest.fixture(scope="module")
def bench(tmp: Path) -> tuple[dict[str, Any], Path]:
    return run(tmp, "benchmark", "--duration", "5")


@pytest.fixture(scope="module")
def bench_arm(tmp: Path) -> tuple[dict[str, Any], Path]:
    return run(tmp, "benchmark", "--reading", "arm", "--duration", "5", name="benchmark-arm")


@pytest.fixture(scope="module")
def bench_fitted(tmp: Path) -> tuple[dict[str, Any], Path]:
    return run(tmp, "benchmark", "--geometry", "fitted", "--duration", "5", name="benchmark-fitted")


@pytest.fixture(scope="module")
def sweep_vm(tmp: Path) -> tuple[dict[str, Any], Path]:
    return run(tmp, "sweep-vm", "--vm", "1,5,20", "--duration", "3", "--jobs", "2")


@pytest.fixture(scope="module")
def sweep_speed(tmp: Path) -> tuple[dict[str, Any], Path]:
    return run(tmp, "sweep-speed", "--duration", "2.5", "--jobs", "1")


@pytest.fixture(scope="module")
def moving_obstacle(tmp: Path) -> tuple[dict[str, Any], Path]:
    return run(tmp, "moving-obstacle", "--duration", "4", "--jobs", "2")


@pytest.fixture(scope="module")
def sweep_lambda(tmp: Path) -> tuple[dict[str, Any], Path]:
    return run(tmp, "sweep-lambda", "--lambda", "1,0.1,0.03", "--vref", "3,5", "--duration", "3", "--jobs", "2")


def link_two(run_: dict[str, Any], obstacle: int) -> dict[str, float]:
    return run_["distance_mm"]["upper_arm"][f"obstacle_{obstacle}"]


# --------------------------------------------------------------------- section 6.1
def test_planar_initial_distances_match_the_paper(planar: tuple[dict[str, Any], Path]) -> None:
    summary, _ = planar
    for r in summary["runs"]:
        # Paper: do1 = 71.66 mm, do2 = 78.43 mm at the start.
        assert link_two(r, 1)["initial"] == pytest.approx(71.66, abs=0.5)
        assert link_two(r, 2)["initial"] == pytest.approx(78.43, abs=0.05)


def test_planar_methods_start_at_equal_null_space_speed(planar: tuple[dict[str, Any], Path]) -> None:
    summary, out = planar
    # Each run's value is its own first recorded ||e_N|| (at rest, (I - J+J) g of Eq. 12),
    # rounded to 6 digits; the rule that matched the gains is tested in test_matching.py.
    target = summary["params"]["matched_initial_null_space_speed"]
    assert target == pytest.approx(0.859743, abs=1e-6)  # rad/s, v_m = 20 m/s, lambda = 1 m
    assert {r["method"] for r in summary["runs"]} == METHOD_NAMES
    for r in summary["runs"]:
        e_N0 = float(read_csv(out / "csv" / f"{r['label']}.csv")[0]["e_N_rad_s"])
        if r["method"] == "cbf-qp":  # no obstacle term in g: at rest the null space has nothing to do
            assert r["initial_null_space_speed"] == 0.0 and e_N0 == 0.0
            continue
        assert r["initial_null_space_speed"] == pytest.approx(target, abs=1e-6)
        assert e_N0 == pytest.approx(target, rel=1e-5)  # the CSV's first sample is the same step


def test_reciprocal_ends_with_link_two_closer_to_obstacle_two(planar: tuple[dict[str, Any], Path]) -> None:
    summary, _ = planar
    rec = next(r for r in summary["runs"] if r["method"] == "reciprocal")
    # Fig. 10: link two drifts toward obstacle two (ours: ~59 mm vs ~140 mm from obstacle one).
    assert link_two(rec, 2)["final"] < link_two(rec, 1)["final"] - 50.0
    assert link_two(rec, 2)["final"] < link_two(rec, 2)["initial"] - 10.0
    assert not rec["collision"]
    assert rec["tracking_error_mm"]["max"] < 0.5  # the tip is held


def test_literal_escape_velocity_does_not_balance_in_6_1(planar: tuple[dict[str, Any], Path]) -> None:
    summary, _ = planar
    ev = next(r for r in summary["runs"] if r["method"] == "escape-velocity")
    # lambda = 1 m (exp(-d), d in m): link two is pushed onto obstacle two, like min-distance.
    assert abs(link_two(ev, 1)["final"] - link_two(ev, 2)["final"]) > 150.0
    assert link_two(ev, 2)["min"] < 5.0
    md = next(r for r in summary["runs"] if r["method"] == "min-distance")
    assert link_two(ev, 2)["min"] == pytest.approx(link_two(md, 2)["min"], abs=3.0)


# --------------------------------------------------------------------- section 6.2
def test_benchmark_tracking_error_after_4s_below_1mm(bench: tuple[dict[str, Any], Path]) -> None:
    summary, _ = bench
    r = summary["runs"][0]
    assert r["tracking_error_mm"]["after_4s_max"] < 1.0
    assert r["tracking_error_mm"]["max"] < 5.0
    assert r["v_m"] == 20.0 and r["lambda"] == 1.0 and r["speed"] == 0.06
    assert summary["params"]["controller"]["kp"] == 200.0
    assert summary["params"]["controller"]["kn"] == 170.0
    assert summary["params"]["controller"]["compensation"] == "gravity"
    assert not r["collision"]
    assert link_two(r, 1)["min"] > 90.0  # v_m = 20 keeps link two away
    assert link_two(r, 1)["initial"] == pytest.approx(100.27, abs=0.05)


def test_benchmark_full_compensation_meets_the_papers_0_2_mm(bench: tuple[dict[str, Any], Path]) -> None:
    grav_run, full_run = bench[0]["runs"]
    assert (grav_run["compensation"], full_run["compensation"]) == ("gravity", "full")
    grav, full = grav_run["tracking_error_mm"], full_run["tracking_error_mm"]
    # Gravity only (the paper's stated controller) misses 0.2 mm after 4 s (settles ~0.6 s
    # later); with Coriolis and centripetal terms the error stays below 0.2 mm after 4 s.
    assert grav["after_4s_max"] > 0.2
    assert 4.0 < grav["settled_below_0_2_s"] < 5.0
    assert full["after_4s_max"] < 0.2
    assert full["max"] < 1.0 < grav["max"]


# --------------------------------------------------------------------- summaries read the run
def bench_spec(**kw: Any) -> RunSpec:
    return RunSpec("escape-velocity", "benchmark", "escape-velocity", ControllerParams(), **kw)


def test_summary_trajectory_is_the_runs_trajectory(bench: tuple[dict[str, Any], Path]) -> None:
    summary, out = bench
    sim, duration = build_simulation(bench_spec(duration=5.0))
    line = sim.trajectory
    assert isinstance(line, Line) and duration == 5.0
    for r in summary["runs"]:
        tr = r["trajectory"]
        assert tr["kind"] == "line"
        assert tr["start_m"] == list(line.start)
        assert tr["direction"] == list(line.direction)
        assert (tr["length_m"], tr["speed"], tr["ramp_s"], tr["t0_s"]) == (line.length, line.speed, line.ramp, line.t0)
        assert tr["duration_s"] == line.duration and r["line_peak_speed"] == tr["peak_speed"] == line.speed
        assert r["speed"] == line.speed and r["duration_s"] == 5.0
        assert r["obstacles_m"] == sim.obstacles.centres.tolist()
    # The paper's reading of Fig. 11, and the experiment's parameters read from the run.
    assert line.start == pytest.approx((0.490, 0.0, 0.784), abs=1e-3)
    assert (tuple(line.direction), line.length, line.ramp, line.speed) == ((-1.0, 0.0, 0.0), 0.40, 1.0, 0.06)
    tr = summary["runs"][0]["trajectory"]
    assert summary["params"]["line"] == {k: tr[k] for k in ("start_m", "direction", "length_m", "ramp_s")}
    assert summary["params"]["run_past_end_s"] is None  # --duration 5 was given
    # The desired positions written to the CSV are the summary's line sampled at their times.
    rebuilt = Line(
        tuple(tr["start_m"]), tuple(tr["direction"]), tr["length_m"], tr["speed"], tr["ramp_s"], t0=tr["t0_s"]
    )
    rows = read_csv(out / "csv" / "escape-velocity.csv")
    for row in rows[:: max(len(rows) // 20, 1)]:
        x_d = rebuilt.sample(float(row["t_s"]))[0]
        assert [float(row[k]) for k in ("x_d_m", "y_d_m", "z_d_m")] == pytest.approx(x_d, abs=2e-6)


def test_summary_limit_fields_are_the_plants_report(bench_arm: tuple[dict[str, Any], Path]) -> None:
    # Rerun the arm reading's first benchmark run step by step: every field of summary.json
    # that the plant counts is that run's limit_report(), and the largest torque step is
    # found at the same step and joint in the recorded torques.
    summary, _ = bench_arm
    r = summary["runs"][0]
    opts = parse_run("benchmark", "--reading", "arm", "--duration", "5")
    sim, duration = build_simulation(benchmark_spec(opts, r["label"], r["method"], r["v_m"], r["lambda"], r["speed"]))
    for _ in range(round(duration / sim.params.dt)):
        sim.step()
    report = sim.limit_report()
    assert set(report) == LIMIT_FIELDS
    assert {k: r[k] for k in LIMIT_FIELDS} == report
    tau, t = sim.recorder.view("tau"), sim.recorder.view("t")
    d = np.abs(np.diff(tau, axis=0))  # every change between consecutive steps
    k, j = np.unravel_index(int(d.argmax()), d.shape)
    assert r["max_torque_step_Nm"] == pytest.approx(d.max(), abs=5e-5)
    assert (r["max_torque_step_t_s"], r["max_torque_step_joint"]) == (pytest.approx(t[k + 1]), int(j) + 1)
    assert max_torque_step(tau, t, first=1)[0] == pytest.approx(report["max_torque_step_Nm"], abs=5e-5)
    assert r["joint_limit_hit"] == (report["joint_limit_steps"] > 0)


def test_arm_reading_keeps_the_shortened_benchmark_inside_the_arms_limits(
    bench: tuple[dict[str, Any], Path],
    bench_arm: tuple[dict[str, Any], Path],
    bench_fitted: tuple[dict[str, Any], Path],
) -> None:
    for r in bench_arm[0]["runs"]:
        assert (r["reading"], r["limit_avoidance"], r["geometry"], r["self_pairs"]) == ("arm", "on", "fitted", 22)
        # Measured: 0 steps at a limit, peak speed 0.98 of the limit, torques 0.11 of theirs.
        assert r["joint_limit_steps"] == 0 and r["max_limit_excursion_deg"] == 0.0 and not r["joint_limit_hit"]
        assert r["max_joint_speed_ratio"] <= 1.0 and r["max_torque_ratio"] <= 1.0
        assert r["self_collisions"] == 0 and not r["collision"] and r["task_scaled_steps"] == 0
        assert r["null_space_limited_steps"] > 1000  # the limits did act: the null-space motion was saturated
        assert r["tracking_error_mm"]["after_4s_max"] < 0.2  # measured 0.106 (gravity), 0.012 (full)
        assert r["min_clearance_mm"] > 50.0  # measured 62.8 mm (link_4, the elbow housing, at the start)
    # The same runs without the limits are past them: the paper reading's speeds (1.51 of the
    # limit) and, on the fitted geometry, joint 5 past its position limit (9.9 deg, 2646 steps).
    for r in bench[0]["runs"]:
        assert r["max_joint_speed_ratio"] > 1.4
    for r in bench_fitted[0]["runs"]:
        assert (r["reading"], r["limit_avoidance"], r["geometry"]) == ("custom", "off", "fitted")
        assert r["joint_limit_steps"] > 1000 and r["max_limit_excursion_deg"] > 5.0 and r["joint_limit_hit"]
        assert r["max_joint_speed_ratio"] > 3.0


def test_arm_reading_outputs_name_the_fitted_links(bench_arm: tuple[dict[str, Any], Path]) -> None:
    summary, out = bench_arm
    params = summary["params"]
    assert (params["reading"], params["limit_avoidance"], params["geometry"]) == ("arm", "on", "fitted")
    assert params["controller"]["limits"] == "on" and params["self_pairs"] == 22
    assert "capsule_radius_m" not in params and params["primitives"]["link_3.module"] == pytest.approx(0.05058)
    for r in summary["runs"]:
        assert tuple(r["distance_mm"]) == FITTED_GROUPS
        dmin = min(d["min"] for role in FITTED_GROUPS for d in r["distance_mm"][role].values())
        assert r["min_clearance_mm"] == pytest.approx(dmin, abs=1e-3)
    for png in FIGURES["benchmark"]:
        with Image.open(out / png) as im:
            assert im.format == "PNG" and im.size[0] >= 400


def test_reading_options_reach_the_simulation() -> None:
    opts = parse_run("benchmark", "--reading", "arm")
    assert (opts.controller.limits, opts.joint_limits, opts.torque_limits, opts.geometry) == (
        "on",
        "flag",
        "flag",
        "fitted",
    )
    assert opts.reading == "arm"
    sim, _ = build_simulation(benchmark_spec(opts, "ev", "escape-velocity", 20.0, 1.0, 0.06))
    assert sim.params.controller.limits == "on"
    assert (sim.params.joint_limits, sim.params.torque_limits) == ("flag", "flag")
    assert sim.robot.geometry == "fitted" and sim.robot.collision.groups == FITTED_GROUPS
    assert len(sim.robot.collision.self_pairs) == 22
    # 6.1 on the fitted geometry: the reduced arm (joints 2, 4, 6), the same groups.
    planar = build_simulation(RunSpec("p", "planar", "escape-velocity", opts.controller, geometry="fitted"))[0]
    assert planar.robot.model.nv == 3 and planar.robot.collision.groups == FITTED_GROUPS
    # Each option overrides the reading; the paper reading is the default.
    opts = parse_run("benchmark", "--reading", "arm", "--geometry", "paper", "--joint-limits", "clamp")
    opts = replace(opts, torque_limits=parse_run("benchmark", "--torque-limits", "saturate").torque_limits)
    assert (opts.controller.limits, opts.geometry, opts.reading) == ("on", "paper", "custom")
    spec = benchmark_spec(opts, "ev", "escape-velocity", 20.0, 1.0, 0.06)
    sim, _ = build_simulation(replace(spec, duration=0.01))
    assert (sim.params.joint_limits, sim.params.torque_limits) == ("clamp", "saturate")
    assert sim.robot.collision.groups == ROLES and sim.robot.collision.self_pairs == ()
    s = simulate(replace(spec, duration=0.01)).summary  # the summary reads the reading from the objects
    assert (s["reading"], s["limit_avoidance"], s["joint_limits"], s["torque_limits"]) == (
        "custom",
        "on",
        "clamp",
        "saturate",
    )
    paper = parse_run("benchmark")
    assert (paper.reading, paper.controller.limits, paper.geometry, paper.torque_limits) == (
        "paper",
        "off",
        "paper",
        "flag",
    )
    assert parse_run("benchmark", "--limit-avoidance", "on").reading == "custom"


def test_orientation_error_is_reported_where_the_task_has_one() -> None:
    spec = RunSpec("pose", "benchmark", "escape-velocity", ControllerParams(orientation="pose"), duration=0.5)
    sim, duration = build_simulation(spec)
    for _ in range(round(duration / spec.dt)):
        sim.step()
    s = run_summary(spec, sim, duration, 0.0, None)
    recorded = np.degrees(sim.recorder.view("orientation_error"))
    assert s["max_orientation_error_deg"] == pytest.approx(recorded.max(), abs=5e-5)
    assert 1e-4 < s["max_orientation_error_deg"] < 0.1  # measured 0.0042 deg: the pose is held


def test_default_benchmark_runs_two_seconds_past_the_line(tmp: Path) -> None:
    sim, duration = build_simulation(bench_spec(speed=0.24))
    assert duration == sim.trajectory.duration + 2.0  # type: ignore[attr-defined]
    assert sim.trajectory.duration == pytest.approx(2.0 + (0.40 - 0.24) / 0.24)  # type: ignore[attr-defined]


def test_planar_summary_reads_the_model_and_the_hold(planar: tuple[dict[str, Any], Path]) -> None:
    summary, out = planar
    params = summary["params"]
    robot = scene_robot("planar")
    assert params["locked_joints"] == [1, 3, 5, 7]  # section 6.1
    assert params["locked_q_deg"] == pytest.approx(np.rad2deg(robot.locked_q[[0, 2, 4, 6]]), abs=1e-9)
    assert params["q0_deg"] == pytest.approx([0.0, -25.0, 0.0, -35.0, 0.0, -10.0, 0.0], abs=1e-9)
    assert params["duration"] == 3.0  # --duration 3
    assert params["gains"] == {
        r["method"]: r["gain"] for r in summary["runs"] if r["method"] not in ("escape-velocity", "cbf-qp")
    }
    for r in summary["runs"]:
        assert r["trajectory"]["kind"] == "hold" and r["speed"] == 0.0 and r["line_peak_speed"] is None
        assert set(r["q_range_deg"]) == {"q2", "q4", "q6"}  # only the free joints move
        first = read_csv(out / "csv" / f"{r['label']}.csv")[0]
        assert [float(first[k]) for k in ("x_d_m", "y_d_m", "z_d_m")] == pytest.approx(r["trajectory"]["point_m"])
        assert [float(first[k]) for k in ("x_m", "y_m", "z_m")] == pytest.approx(r["trajectory"]["point_m"], abs=2e-6)


# --------------------------------------------------------------------- Figs. 16-17
def test_sweep_vm_clearance_grows_across_the_critical_range(sweep_vm: tuple[dict[str, Any], Path]) -> None:
    summary, _ = sweep_vm
    mins = {r["v_m"]: link_two(r, 1)["min"] for r in summary["runs"]}
    assert mins[1.0] < mins[5.0] < mins[20.0]
    assert mins[1.0] < 30.0  # below the critical v_m link two comes close
    assert mins[5.0] > 50.0  # at v_m = 5 it stays clear
    assert mins[20.0] > 95.0


def test_sweep_speed_faster_task_comes_closer(sweep_speed: tuple[dict[str, Any], Path]) -> None:
    summary, out = sweep_speed
    mins = {r["speed"]: link_two(r, 1)["min"] for r in summary["runs"]}
    assert set(mins) == {0.06, 0.24, 0.48}
    assert all(r["v_m"] == 5.0 for r in summary["runs"])
    assert mins[0.24] < mins[0.06] - 20.0
    assert mins[0.48] < mins[0.06] - 20.0
    # Fig. 17's horizontal axis: the measured tip x starts at 0.49 m and decreases.
    rows = read_csv(out / "csv" / "speed_0.48.csv")
    x = np.array([float(r["x_m"]) for r in rows])
    assert x[0] == pytest.approx(0.49, abs=0.002)
    assert x[-1] < x[0] - 0.3


# --------------------------------------------------------------------- length scale
def test_lambda_shrinking_balances_link_two_in_6_1(sweep_lambda: tuple[dict[str, Any], Path]) -> None:
    summary, _ = sweep_lambda
    bal = {b["lambda"]: b["abs_diff_final_mm"] for b in summary["planar_balance"]}
    # Measured by sweep-lambda: final |do1 - do2| ~260 mm (1 m), ~140 (0.1 m), ~57 (0.03 m) at 3 s.
    assert bal[1.0] > bal[0.1] + 50.0 > bal[0.03] + 100.0
    assert bal[1.0] > 200.0
    assert bal[0.03] < 80.0
    runs = [r for r in summary["runs"] if r["part"] == "planar"]
    target = summary["params"]["planar"]["matched_initial_null_space_speed"]
    for r in runs:  # compared at the initial null-space speed of the paper's lambda = 1 m, v_m = 20 m/s
        assert r["initial_null_space_speed"] == pytest.approx(target, abs=1e-6)


def test_lambda_shrinking_lowers_the_fig16_threshold(sweep_lambda: tuple[dict[str, Any], Path]) -> None:
    summary, _ = sweep_lambda
    thr = {t["lambda"]: t for t in summary["threshold"]}
    # v_ref = 3 m/s at the initial clearance fails at lambda = 1 m but suffices at 0.03 m.
    assert thr[1.0]["min_distance_mm"]["3.0"] < 50.0
    assert thr[0.03]["min_distance_mm"]["3.0"] > 50.0
    assert thr[1.0]["critical_v_ref"] == 5.0
    assert thr[0.03]["critical_v_ref"] == 3.0
    # ... while the equivalent v_m = v_ref exp(d0 / lambda) grows.
    assert thr[0.03]["critical_v_m"] > 10 * thr[1.0]["critical_v_m"]
    d0 = summary["params"]["threshold"]["d_ref_m"]
    assert thr[1.0]["critical_v_m"] == pytest.approx(5.0 * math.exp(d0 / 1.0), rel=1e-9)


# --------------------------------------------------------------------- moving obstacles
def test_smoothed_update_removes_the_torque_spike(moving_obstacle: tuple[dict[str, Any], Path]) -> None:
    summary, _ = moving_obstacle
    step = summary["params"]["step"]
    assert step["time_s"] == 3.0 and step["displacement_m"] == [0.0, 0.007, 0.0]
    runs = {r["label"]: r for r in summary["runs"]}
    raw, smooth, still = (runs[f"step-{k}"] for k in ("raw", "smoothed", "none"))
    assert raw["max_torque_step_Nm"] > 10.0  # measured 24.9 N·m on joint 1, at the update
    assert raw["max_torque_step_joint"] == 1 and 3.0 <= raw["max_torque_step_t_s"] <= 3.001
    assert raw["max_torque_step_after_update_Nm"] == raw["max_torque_step_Nm"]
    assert smooth["max_torque_step_Nm"] < 2.0  # the target; measured 1.18, the run's own start
    assert smooth["max_torque_step_Nm"] == pytest.approx(still["max_torque_step_Nm"], abs=1e-3)
    assert smooth["max_torque_step_after_update_Nm"] < 0.1  # measured 0.018 N·m
    assert still["max_torque_step_Nm"] < 2.0  # measured 1.18 N·m (the configuration change at 0.9 s)
    assert step["max_torque_step_Nm"] == {
        k: runs[f"step-{k}"]["max_torque_step_Nm"] for k in ("none", "raw", "smoothed")
    }
    lag = summary["params"]["smoothing"]
    assert lag["lag_90_s"] == pytest.approx(0.1312, abs=1e-4)  # 3.890 / 30 rad/s, plus the 3 ms ramp of 7 mm
    assert lag["lag_90_measured_s"] == pytest.approx(lag["lag_90_s"], abs=1e-3)
    assert lag["ramp_lag_s"] == pytest.approx(2.0 / 30.0)


def test_forearm_approach_is_escaped_by_the_escape_velocity(moving_obstacle: tuple[dict[str, Any], Path]) -> None:
    summary, _ = moving_obstacle
    runs = {r["label"]: r for r in summary["runs"]}
    approach = summary["params"]["approach"]
    assert approach["speed_m_s"] == 0.2 and approach["arrival_s"] == pytest.approx(2.0)
    none = runs["approach-no-avoidance"]
    # Without avoidance the obstacle ends inside the forearm (on its axis: -40 mm, the capsule radius).
    assert none["collision"] and none["distance_mm"]["forearm"]["obstacle_1"]["min"] < -35.0
    ev = runs["approach-ev-lambda-1"]
    assert not ev["collision"] and ev["min_clearance_mm"] > 50.0  # measured 98 mm
    assert ev["min_clearance_mm"] == approach["min_clearance_mm"]["approach-ev-lambda-1"]
    for m in ("reciprocal", "min-distance", "squared-distance"):
        assert runs[f"approach-{m}"]["gain"] == approach["gains"][m] > 0.0
        assert runs[f"approach-{m}"]["obstacles_m"] == [list(approach["end_m"])]  # it stopped there


def test_critical_v_ref_is_the_start_of_the_clear_tail() -> None:
    v = [0.1, 1.0, 3.0, 5.0, 10.0]
    assert critical_v_ref(v, [20, 60, 10, 70, 90], 50.0) == 5.0  # a pass below a fail does not count
    assert critical_v_ref(v, [60, 60, 60, 70, 90], 50.0) == 0.1
    assert critical_v_ref(v, [60, 60, 60, 70, 40], 50.0) is None
    assert critical_v_ref(v[::-1], [90, 70, 10, 60, 20], 50.0) == 5.0  # grid order does not matter


def test_referenced_escape_velocity_is_eq_18() -> None:
    d = np.linspace(-0.01, 0.3, 31)
    ref = ReferencedEscapeVelocity(v_ref=2.0, length_scale=0.05, d_ref=0.1)
    assert ref.v_m == pytest.approx(2.0 * math.exp(2.0))
    assert_allclose(ref.escape_speed(d), EscapeVelocity(v_m=ref.v_m, length_scale=0.05).escape_speed(d), rtol=1e-12)
    assert ref.escape_speed(np.array([0.1]))[0] == pytest.approx(2.0)
    with pytest.raises(InvalidParameter):
        ReferencedEscapeVelocity(v_ref=1.0, length_scale=1e-4, d_ref=0.1)


# --------------------------------------------------------------------- output contract
def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


FIGURES = {
    "planar-two-obstacles": ["fig09_escape_velocity.png", "fig10_reciprocal.png", "fig09_10_all_methods.png"],
    "benchmark": [
        "fig11_desired_trajectory.png",
        "fig12_tracking_error.png",
        "fig13_joint_velocities.png",
        "fig15_null_space_error.png",
        "benchmark_link_distances.png",
    ],
    "sweep-vm": ["fig16_distance_vs_vm.png"],
    "sweep-speed": ["fig17_distance_vs_tip_x.png"],
    "sweep-lambda": ["lambda_planar_balance.png", "lambda_fig16_threshold.png"],
    "moving-obstacle": ["moving_step_torque.png", "moving_approach_clearance.png"],
}


@pytest.mark.parametrize("name", list(FIGURES))
def test_outputs_exist_and_parse(name: str, request: pytest.FixtureRequest) -> None:
    fixture = {"planar-two-obstacles": "planar", "benchmark": "bench"}.get(name, name.replace("-", "_"))
    summary, out = request.getfixturevalue(fixture)
    assert summary["experiment"] == name
    assert isinstance(summary["params"], dict) and "controller" in summary["params"]
    for png in FIGURES[name]:
        with Image.open(out / png) as im:
            assert im.format == "PNG" and im.size[0] >= 400
    assert summary["runs"]
    for r in summary["runs"]:
        assert r["method"] in METHOD_NAMES
        for key in ("v_m", "lambda", "speed", "max_joint_speed", "max_e_N", "collision", "wall_s"):
            assert key in r
        # The plant's figure: the first step's torque (from rest, at t = 0) is not a change.
        assert r["max_torque_step_Nm"] >= 0.0 and r["max_torque_step_t_s"] >= 1e-3
        # The reading as run, and the plant's limit counts beside the recorded flags.
        assert (r["reading"], r["limit_avoidance"], r["geometry"], r["self_pairs"]) == ("paper", "off", "paper", 0)
        assert (r["joint_limits"], r["torque_limits"]) == ("flag", "flag")
        assert r["joint_limit_hit"] == (r["joint_limit_steps"] > 0)
        assert r["torque_over_limit"] == (r["torque_over_steps"] > 0)
        assert r["task_scaled_steps"] == r["null_space_limited_steps"] == 0  # no limits in the controller
        assert r["max_orientation_error_deg"] is None  # position-only task
        dmin = min(d["min"] for role in ROLES for d in r["distance_mm"][role].values())
        assert r["min_clearance_mm"] == pytest.approx(dmin, abs=1e-3)
        assert set(r["tracking_error_mm"]) >= {"max", "after_4s_max"}
        assert isinstance(r["collision"], bool)
        assert r["diverged"] is None
        if r["scene"] in ("benchmark", "approach"):
            n_obs = 1
        else:
            n_obs = len(summary["params"].get("obstacles_m") or summary["params"]["planar"]["obstacles_m"])
        assert set(r["distance_mm"]) == set(ROLES)
        for role in ROLES:
            assert set(r["distance_mm"][role]) == {f"obstacle_{j + 1}" for j in range(n_obs)}
            for d in r["distance_mm"][role].values():
                assert d["min"] <= d["initial"] + 1e-9 and d["min"] <= d["final"] + 1e-9
        rows = read_csv(out / "csv" / f"{r['label']}.csv")
        t = np.array([float(row["t_s"]) for row in rows])
        assert t[0] == 0.0 and (np.diff(t) > 0).all()
        assert t[-1] == pytest.approx(r["simulated_s"] - 1e-3, abs=1e-6)  # last recorded step
        d = np.array([float(row["d_upper_arm_obstacle_1_mm"]) for row in rows])
        assert d[0] == pytest.approx(link_two(r, 1)["initial"], abs=1e-3)
        assert d[-1] == pytest.approx(link_two(r, 1)["final"], abs=1e-3)
        assert d.min() >= link_two(r, 1)["min"] - 1e-3
        err = np.array([float(row["error_mm"]) for row in rows])
        assert err.max() <= r["tracking_error_mm"]["max"] + 1e-5


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "benchmark", "--kp", "-1"],
        ["run", "benchmark", "--method", "nearest"],
        ["run", "benchmark", "--vm", "1,2"],
        ["run", "sweep-vm", "--method", "reciprocal"],
        ["run", "benchmark", "--lambda", "0"],
        ["run", "benchmark", "--dt", "nan"],
        ["run", "sweep-lambda", "--vref", "-1"],
    ],
)
def test_bad_options_exit_2(argv: list[str], tmp: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main([*argv, "--out", str(tmp / "bad"), "--quiet"])
    assert exc.value.code == 2
    assert not (tmp / "bad" / "summary.json").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["run", "planar-two-obstacles", "--speed", "0.1"],
            "lwa4-avoid run: error: --speed does not apply to planar-two-obstacles: section 6.1 holds the tip still\n",
        ),
        (
            ["run", "all", "--speed", "0.1"],
            "lwa4-avoid run: error: --speed does not apply to planar-two-obstacles: section 6.1 holds the tip "
            "still (run the line experiments one by one to set their speed)\n",
        ),
        (
            ["run", "benchmark", "--speed", "0.5"],
            "lwa4-avoid run: error: speed must be in (0, 0.4] m/s, got 0.5: the 0.4 m line with 1 s ramps "
            "peaks at length / ramp = 0.4 m/s\n",
        ),
        (
            ["run", "sweep-speed", "--speed", "0.06,0.41"],
            "lwa4-avoid run: error: speed must be in (0, 0.4] m/s, got 0.41: the 0.4 m line with 1 s ramps "
            "peaks at length / ramp = 0.4 m/s\n",
        ),
        (
            ["run", "sweep-lambda", "--method", "reciprocal"],
            "lwa4-avoid run: error: sweep-lambda sweeps lambda of the escape-velocity method; "
            "--method must be escape-velocity\n",
        ),
    ],
)
def test_speed_that_would_be_ignored_or_capped_is_refused(
    argv: list[str], message: str, tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp / "refused"
    with pytest.raises(SystemExit) as exc:
        cli.main([*argv, "--out", str(out), "--quiet", "--duration", "0.05"])
    assert exc.value.code == 2
    assert capsys.readouterr().err == message
    assert not out.exists()


def test_speed_at_the_lines_peak_is_accepted(tmp: Path) -> None:
    # 0.4 m/s = length / ramp: the two ramps just meet, the trapezoid reaches the cruise speed.
    summary, _ = run(tmp, "benchmark", "--speed", "0.4", "--duration", "0.05", "--jobs", "1")
    r = summary["runs"][0]
    assert r["speed"] == r["line_peak_speed"] == r["trajectory"]["peak_speed"] == 0.4
    assert r["trajectory"]["duration_s"] == pytest.approx(2.0)


def test_run_all_writes_every_experiment(tmp: Path) -> None:
    out = tmp / "all"
    argv = ["run", "all", "--duration", "0.3", "--lambda", "1", "--vref", "5", "--jobs", "1", "--quiet"]
    assert cli.main([*argv, "--out", str(out)]) == 0
    info = json.loads((out / "all.json").read_text())
    assert set(info["experiments"]) == set(FIGURES)
    assert info["total_wall_s"] >= sum(info["experiments"].values()) - 1.0
    for name, pngs in FIGURES.items():
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["experiment"] == name
        assert all(r["simulated_s"] == pytest.approx(0.3) for r in summary["runs"])
        assert all((out / name / png).stat().st_size > 5000 for png in pngs)
    assert "planar_balance" in (out / "tables.txt").read_text()
