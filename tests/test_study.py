"""The Monte-Carlo study without Dask: statistics, the scene generator, the methods, one run's metrics.

The statistics are held to hand cases and closed forms; the generator's scenes to coal's
distances and to inverse kinematics; one run's metrics to the experiments' own runner.
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pyarrow as pa
import pytest
from numpy.testing import assert_allclose

from app.study import args as study_args
from app.study import methods, report, scenes, stats, tables
from app.study.metrics import run
from app.study.store import SCHEMA
from robot import description as desc
from robot import feeding_scene as fs
from robot import patient as pt
from robot.distances import CoalDistances
from robot.errors import InvalidParameter
from robot.objectives import METHODS, EscapeVelocity, make_objective
from robot.params import default

# ----------------------------------------------------------------------------- statistics


def _wilson_by_quadratic(k: int, n: int, z: float) -> tuple[float, float]:
    """The two roots p of (k/n - p)^2 = z^2 p (1 - p) / n, i.e. (n + z^2) p^2 - (2k + z^2) p + k^2/n = 0."""
    a, b, c = n + z * z, -(2 * k + z * z), k * k / n
    disc = math.sqrt(b * b - 4 * a * c)
    return (-b - disc) / (2 * a), (-b + disc) / (2 * a)


@pytest.mark.parametrize(("k", "n"), [(8, 10), (1, 20), (81, 263), (15, 15)])
def test_wilson_solves_the_score_equation(k: int, n: int) -> None:
    assert_allclose(stats.wilson(k, n), _wilson_by_quadratic(k, n, stats.Z95), atol=1e-12)


def test_wilson_textbook_values() -> None:
    # 8/10 at 95 %: 0.490 to 0.943 (the usual worked example); 0/n: upper bound z^2 / (n + z^2).
    lo, hi = stats.wilson(8, 10)
    assert (round(lo, 3), round(hi, 3)) == (0.490, 0.943)
    assert stats.wilson(0, 10) == (0.0, pytest.approx(stats.Z95**2 / (10 + stats.Z95**2)))


def test_wilson_refuses_bad_counts() -> None:
    for k, n in ((11, 10), (-1, 10), (0, 0)):
        with pytest.raises(InvalidParameter, match="k"):
            stats.wilson(k, n)


def test_mcnemar_hand_cases() -> None:
    # b = 1, c = 5: n = 6, P(X <= 1) = 7/64, P(X = 1) = 6/64.
    assert stats.mcnemar(1, 5) == pytest.approx((14 / 64, 2 * (7 / 64 - 3 / 64)))
    # b = 0, c = 6: P(X = 0) = 1/64.
    assert stats.mcnemar(0, 6) == pytest.approx((2 / 64, 1 / 64))
    # symmetric in b and c; equal counts give 1; no discordant pair gives 1.
    assert stats.mcnemar(5, 1) == stats.mcnemar(1, 5)
    assert stats.mcnemar(3, 3) == pytest.approx((1.0, 1.0))
    assert stats.mcnemar(0, 0) == (1.0, 1.0)


def test_holm_hand_cases() -> None:
    assert stats.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert stats.holm([0.5, 0.6]) == pytest.approx([1.0, 1.0])
    assert stats.holm([0.001, 0.2, 0.01, 0.04]) == pytest.approx([0.004, 0.2, 0.03, 0.08])
    with pytest.raises(InvalidParameter):
        stats.holm([0.1, math.nan])


def test_bootstrap_interval() -> None:
    assert stats.bootstrap_mean(np.full(30, 2.5), seed=1) == pytest.approx((2.5, 2.5, 2.5))
    x = np.random.default_rng(3).normal(1.0, 2.0, size=400)
    mean, lo, hi = stats.bootstrap_mean(x, seed=4, n_boot=4000)
    half = stats.Z95 * x.std(ddof=1) / math.sqrt(x.size)  # the normal interval of a mean
    assert mean == pytest.approx(x.mean())
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.1)
    assert (lo + hi) / 2 == pytest.approx(mean, abs=0.1 * half)


# ----------------------------------------------------------------------------- scenes


@pytest.mark.parametrize("family", scenes.FAMILIES)
def test_generator_is_deterministic(family: str) -> None:
    a = [scenes.generate(7, family, i) for i in range(3)]
    assert a == [scenes.generate(7, family, i) for i in (0, 1, 2)]
    assert a[0] != a[1] and a[0] != scenes.generate(8, family, 0)


@pytest.mark.parametrize("family", scenes.FAMILIES)
def test_scenes_start_clear_of_the_arm(family: str) -> None:
    """coal's distances (independent of the step's kernels) at the start: every obstacle clear."""
    robot = scenes.robot_of(family)
    for i in range(4):
        s = scenes.generate(11, family, i)
        coal = CoalDistances(robot, np.array(s.centres), np.array(s.radii))
        d = coal.compute(robot.model, robot.model.createData(), scenes.q0_of_family(family)).d
        assert d.min() == pytest.approx(s.start_clearance, abs=1e-6)
        assert d.min() >= scenes.MIN_START_CLEARANCE


def _ik_position(family: str, target: np.ndarray) -> float:
    """Damped least squares on the tip position from the start: the residual [m]."""
    robot = scenes.robot_of(family)
    model, data = robot.model, robot.model.createData()
    q = scenes.q0_of_family(family)
    for _ in range(200):
        pin.framesForwardKinematics(model, data, q)
        e = target - data.oMf[robot.tool_frame_id].translation
        J = pin.computeFrameJacobian(model, data, q, robot.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), e)
    pin.framesForwardKinematics(model, data, q)
    return float(np.linalg.norm(target - data.oMf[robot.tool_frame_id].translation))


def test_spheres_tasks_are_reachable() -> None:
    for i in range(4):
        start, u, length = scenes.generate(5, "spheres", i).line  # type: ignore[misc]
        assert _ik_position("spheres", np.add(start, np.multiply(length, u))) < 1e-6


def test_feeding_scene_keeps_the_mouth_rule_and_is_reachable() -> None:
    s = scenes.generate(2, "feeding", 3)
    start, u, length = s.line  # type: ignore[misc]
    mouth = np.add(start, np.multiply(length, u))
    face = next(k for k, sp in enumerate(pt.patient_spheres()) if sp.name == "face")
    gap = np.linalg.norm(mouth - np.array(s.centres[face])) - s.radii[face]
    assert gap == pytest.approx(pt.MOUTH_GAP + desc.SPOON_BOWL_LENGTH / 2, abs=1e-9)  # the lips are the face's front
    q = fs.solve_q0(scenes.robot_of("feeding"), fs.feeding_q0(), target=mouth, steps=60)
    pos, tilt = fs.level_error(scenes.robot_of("feeding"), q)
    assert tilt < 1e-6 and np.linalg.norm(fs.bowl_pose(scenes.robot_of("feeding"), q).translation - mouth) < 1e-6
    assert pos > 0.3  # it did move to the mouth, away from the plate


def test_on_path_flag() -> None:
    s = scenes.generate(1, "spheres", 0)
    start, u, length = s.line  # type: ignore[misc]
    mid = np.add(start, np.multiply(length / 2, u))
    on = replace(s, centres=(tuple(mid),), radii=(0.02,))
    away = replace(
        s, centres=(tuple(mid + 0.3 * np.cross(u, [0.0, 0.0, 1.0]) / np.linalg.norm(np.cross(u, [0, 0, 1]))),)
    )
    assert scenes.on_tip_path(on, 10.0)
    assert not scenes.on_tip_path(replace(away, radii=(0.02,)), 10.0)


def test_generator_refuses_bad_input() -> None:
    with pytest.raises(InvalidParameter, match="seed"):
        scenes.generate(-1, "spheres", 0)
    with pytest.raises(InvalidParameter, match="family"):
        scenes.generate(0, "cubes", 0)
    with pytest.raises(InvalidParameter, match="index"):
        scenes.generate(0, "planar", -2)


# ----------------------------------------------------------------------------- methods and one run


def test_methods_come_from_methods_table() -> None:
    labels = methods.labels()
    assert labels[:2] == ("ev-lambda-1", "ev-lambda-0.1")
    assert set(labels[2:]) == set(METHODS) - {EscapeVelocity.name}
    ev = EscapeVelocity(v_m=default("v_m"), length_scale=default("length_scale"))
    d = np.array([default("match_distance")])
    for m in methods.study_methods():
        if "gain" in dict(m.kwargs):  # asks for the paper escape velocity's speed at 0.1 m
            assert_allclose(m.objective().escape_speed(d), ev.escape_speed(d), rtol=1e-12)
    rec = dict(methods.select(("reciprocal",))[0].kwargs)["gain"]
    assert rec == pytest.approx(20.0 * math.exp(-0.1) * 0.1**2)  # k / d^2 = v_m exp(-d / lambda)
    with pytest.raises(InvalidParameter, match="methods"):
        methods.select(("escape",))


def test_one_run_matches_the_experiment_runner() -> None:
    """The 6.1 scene with the paper's point obstacles, through the study and through ``lwa4-avoid run``."""
    from app.experiments.runner import simulate
    from app.experiments.specs import PLANAR_OBSTACLES, RunSpec
    from robot.controller import ControllerParams

    base = scenes.generate(0, "planar", 0)
    scene = replace(base, centres=PLANAR_OBSTACLES, radii=(0.0, 0.0), start_clearance=math.nan)
    duration = 1.5
    row = run(scene, methods.select(("ev-lambda-1",))[0], duration, default("dt"))
    spec = RunSpec(
        "ref",
        "planar",
        "escape-velocity",
        ControllerParams(task_axes=(0, 2), limits="on"),
        duration=duration,
        geometry="fitted",
    )
    summary = simulate(spec).summary
    least = min(v["min"] for link in summary["distance_mm"].values() for v in link.values())
    assert row["min_clearance_mm"] == pytest.approx(least, abs=1e-3)
    assert row["collision"] == (least < 0.0)
    assert row["max_tracking_error_mm"] == pytest.approx(summary["tracking_error_mm"]["max"], abs=1e-3)
    assert set(row) == set(SCHEMA.names)


def test_metrics_of_a_collision() -> None:
    """A sphere swallowing the forearm's middle at the start is a collision from the first step on."""
    s = scenes.generate(0, "spheres", 0)
    skeleton = scenes._start("spheres")[2]
    elbow_wrist = (skeleton[4] + skeleton[6]) / 2
    hit = replace(s, centres=(tuple(elbow_wrist),), radii=(0.1,))
    row = run(hit, methods.select(("reciprocal",))[0], 0.05, default("dt"))
    assert row["collision"] and not row["clear"] and not row["success"]
    assert row["min_clearance_mm"] < -50.0  # 100 mm sphere on the axis of a capsule of radius < 50 mm
    assert row["time_below_safe_s"] == pytest.approx(0.05, abs=2e-3)


# ----------------------------------------------------------------------------- options


def test_study_help_is_light() -> None:
    code = (
        "import sys, argparse; import app.study.args as a; a.add_arguments(argparse.ArgumentParser()); "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'numpy', 'pinocchio', 'dask', 'distributed'}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    assert study_args.FAMILY_NAMES == scenes.FAMILIES


@pytest.mark.parametrize(
    ("argv", "name"),
    [
        (["--scenes", "0"], "scenes"),
        (["--seed", "-3"], "seed"),
        (["--families", "spheres,cubes"], "family"),
        (["--methods", "ev-lambda-1,nope"], "methods"),
        (["--duration", "-1"], "duration"),
        (["--batch-size", "0"], "batch_size"),
        (["--workers", "0"], "workers"),
        (["--timeout", "0"], "timeout"),
    ],
)
def test_bad_options_end_with_an_error_naming_them(argv: list[str], name: str, capsys: pytest.CaptureFixture) -> None:
    from app.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["study", *argv, "--out", "/nonexistent/never-written"])
    assert exc.value.code == 2
    assert name in capsys.readouterr().err


def test_objective_of_every_method_builds() -> None:
    for m in methods.study_methods():
        assert type(m.objective()) is type(make_objective(m.method))


# ----------------------------------------------------------------------------- summary


def _table(clear_a: list[bool], clear_b: list[bool], tracked_b: list[bool] | None = None) -> pa.Table:
    """A runs table of two methods on the same spheres scenes, only the outcomes set."""
    rows = []
    for i, (ca, cb) in enumerate(zip(clear_a, clear_b, strict=True)):
        for method, clear, tracked in (
            ("ev-lambda-1", ca, True),
            ("reciprocal", cb, tracked_b[i] if tracked_b else True),
        ):
            row = dict.fromkeys(SCHEMA.names, 0.0)
            row.update(family="spheres", index=i, method=method, on_path=False, n_obstacles=1, clear=clear)
            row.update(tracked=tracked, success=clear and tracked, collision=not clear, self_collision=False)
            row.update(
                min_clearance_mm=10.0 if clear else -5.0, joint_limit_steps=0, task_scaled_steps=0, diverged=False
            )
            rows.append(row)
    return pa.Table.from_pylist(rows, schema=SCHEMA)


def test_claim_verdicts_follow_the_paired_test() -> None:
    n = 20
    better = report.summarize(
        _table([True] * n, [True] * 10 + [False] * 10), ["spheres"], ["ev-lambda-1", "reciprocal"]
    )
    test = better["claim"]["tests"][0]
    assert test["clear"]["a_only"] == 10 and test["clear"]["b_only"] == 0
    assert test["clear"]["exact_p"] == pytest.approx(2 / 2**10)
    assert test["verdict"] == "supported"
    md = tables.markdown(better, ["spheres"], ["ev-lambda-1", "reciprocal"])
    assert "| ev-lambda-1 | 100.0 % vs 50.0 % | 10 / 0 | 0.002 (0.002) |" in md and "**supported**" in md
    assert test["min_clearance_diff_mm"]["mean"] == pytest.approx(7.5)  # 10 scenes 15 mm apart, 10 equal
    assert better["per_method"]["all"]["reciprocal"]["clear"]["ci95"] == pytest.approx(stats.wilson(10, 20), abs=1e-4)
    worse = report.summarize(_table([True] * 10 + [False] * 10, [True] * n), ["spheres"], ["ev-lambda-1", "reciprocal"])
    assert worse["claim"]["tests"][0]["verdict"] == "contradicted"
    tie = report.summarize(
        _table([True] * 19 + [False], [True] * 18 + [False] * 2), ["spheres"], ["ev-lambda-1", "reciprocal"]
    )
    assert tie["claim"]["tests"][0]["verdict"] == "not shown"  # 1 discordant pair: p = 1
    tracks = report.summarize(
        _table([True] * n, [False] * 10 + [True] * 10, [True] * 10 + [False] * 10),
        ["spheres"],
        ["ev-lambda-1", "reciprocal"],
    )
    assert tracks["claim"]["tests"][0]["verdict"] == "supported"  # the reciprocal tracks worse, not the escape velocity


def test_skipped_pairs_are_not_run() -> None:
    from app.study.engine import StudyConfig

    c = StudyConfig(0, 4, ("spheres", "feeding"), ("ev-lambda-1", "cbf-qp"), 1.0, 1e-3, 2, (("cbf-qp", "feeding"),))
    assert c.methods_of("feeding") == ("ev-lambda-1",) and c.methods_of("spheres") == ("ev-lambda-1", "cbf-qp")
    assert c.runs() == 4 * 3
