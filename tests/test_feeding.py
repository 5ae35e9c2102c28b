"""The assistive-feeding scene: the spoon, the patient, the start configuration, the head's
motion, a short feeding run and the ``feeding`` experiment's outputs."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose
from test_model import dh_chain

from app import cli
from app.experiments import feeding as fx
from app.experiments.cli import options_of
from app.experiments.specs import RUN_ALL
from robot import description as desc
from robot import feeding_scene as fs
from robot import fit
from robot import model as robot_model
from robot import patient as pt
from robot.errors import InvalidParameter
from robot.matching import initial_null_space_speed
from robot.rotation import Rotation, Swing, axis_angle
from robot.sim import Obstacles, Simulation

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
ANSUR_II_MEN_MEAN_MM = {
    "head_breadth": 155,
    "head_length": 199,
    "bizygomatic_breadth": 143,
    "menton_sellion_length": 124,
    "tragion_top_of_head": 131,
    "neck_circumference": 398,
    "biacromial_breadth": 416,
    "chest_breadth": 332,
    "chest_depth": 255,
    "acromion_radiale_length": 336,
    "biceps_circumference_flexed": 358,
    "sitting_height": 918,
    "acromion_height_sitting": 599,
}
"""The cited table (robot/feeding_scene.py, docs/RESULTS.md): ANSUR II, men, means [mm]."""


@pytest.fixture(scope="module")
def spoon() -> robot_model.RobotModel:
    return robot_model.load(geometry="fitted", tool="spoon")


def bowl_expected(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bowl's centre and normal from the DH product and the spoon's constants."""
    T7 = dh_chain(q)[7]
    p = T7 @ np.array([desc.SPOON_BOWL_X, 0.0, desc.SPOON_MOUNT_Z, 1.0])
    return p[:3], -T7[:3, 2]


# --------------------------------------------------------------------------- the spoon
@pytest.mark.parametrize("q", [desc.Q0, fs.feeding_q0()], ids=["q0", "feeding_q0"])
def test_bowl_frame_is_the_constants_on_the_flange(spoon: robot_model.RobotModel, q: np.ndarray) -> None:
    M = fs.bowl_pose(spoon, q)
    p, n = bowl_expected(q)
    assert_allclose(M.translation, p, atol=1e-12)
    assert_allclose(M.rotation @ np.array(desc.SPOON_BOWL_NORMAL), n, atol=1e-12)
    assert spoon.tool == "spoon" and spoon.model.frames[spoon.tool_frame_id].name == desc.SPOON_FRAME
    assert_allclose(spoon.tool_local, [0.1675, 0.0, 0.083], atol=1e-15)
    assert spoon.reach == pytest.approx(0.317248 + 0.328 + math.hypot(0.1675, 0.083), abs=1e-12)


def test_turning_joint_7_swings_the_bowl_round_the_flange_axis(spoon: robot_model.RobotModel) -> None:
    q = fs.feeding_q0()
    p0 = fs.bowl_pose(spoon, q).translation
    T7 = dh_chain(q)[7]
    axis, flange = T7[:3, 2], T7[:3, 3] + desc.SPOON_MOUNT_Z * T7[:3, 2]
    for turn in (0.1, math.pi / 2, math.pi):
        p = fs.bowl_pose(spoon, q + np.eye(7)[6] * turn).translation
        assert float(np.linalg.norm(p - p0)) == pytest.approx(2 * desc.SPOON_BOWL_X * math.sin(turn / 2), abs=1e-12)
        r = p - flange
        assert float(r @ axis) == pytest.approx(0.0, abs=1e-12)  # in the flange's plane
        assert float(np.linalg.norm(r)) == pytest.approx(desc.SPOON_BOWL_X, abs=1e-12)


def test_spoon_primitives_on_joint_7_cover_the_drawn_spoon(spoon: robot_model.RobotModel) -> None:
    prims = [p for p in spoon.collision.primitives if p.group == "spoon"]
    assert [p.name for p in prims] == list(desc.SPOON_PRIMITIVES)
    handle, bowl = prims
    assert [p.joint for p in prims] == [spoon.tool_joint] * 2 == [spoon.model.getJointId("joint_7")] * 2
    assert (handle.radius, handle.half_length) == (0.006, 0.075)
    assert bowl.radius == desc.SPOON_BOWL_WIDTH / 2 and bowl.half_length == pytest.approx(0.0075, abs=1e-15)
    assert_allclose(handle.centre, [0.075, 0.0, desc.SPOON_MOUNT_Z], atol=1e-15)
    assert_allclose(bowl.centre, [desc.SPOON_BOWL_X, 0.0, desc.SPOON_MOUNT_Z + 0.004], atol=1e-15)
    mesh_dir = robot_model.URDF_PATH.parent / "meshes"
    fitted = [replace(p, centre=tuple(np.subtract(p.centre, (0.0, 0.0, desc.TOOL_OFFSET)))) for p in _fit_prims(prims)]
    for part in ("handle", "bowl"):
        mesh = trimesh.load(mesh_dir / f"spoon_{part}.stl")
        assert mesh.is_watertight
        v = np.asarray(mesh.vertices, dtype=float)  # the spoon link's frame: the flange face
        assert fit.excess(v, fitted).max() < 1e-6
    # and the paper geometry carries the same two capsules after its four
    paper = robot_model.load(tool="spoon")
    assert paper.collision.groups == ("base", "upper_arm", "forearm", "tool", "spoon")
    assert paper.collision.primitives[4:] == tuple(prims) and paper.collision.self_pairs == ()


def _fit_prims(prims: list[Any]) -> list[fit.FittedPrimitive]:
    return [fit.FittedPrimitive("spoon", p.name, p.centre, p.axis, p.half_length, p.radius) for p in prims]


def test_flange_tool_is_unchanged(robot: robot_model.RobotModel) -> None:
    assert robot.tool == "flange" and robot.model.frames[robot.tool_frame_id].name == desc.TOOL_FRAME
    assert robot.urdf_path == robot_model.URDF_PATH
    assert "spoon" not in robot.collision.groups
    with pytest.raises(InvalidParameter, match="tool must be one of flange, spoon"):
        robot_model.load(tool="fork")  # type: ignore[arg-type]


def test_spoon_self_pairs_are_clear_at_both_starts(spoon: robot_model.RobotModel) -> None:
    names = [p.name for p in spoon.collision.primitives]
    pairs = {(names[a], names[b]) for a, b in spoon.collision.self_pairs}
    assert pairs == set(desc.FITTED_SELF_PAIRS) | set(desc.SPOON_SELF_PAIRS)
    assert len(spoon.collision.self_pairs) == 22 + 14
    for q in (desc.Q0, fs.feeding_q0()):
        sim = Simulation(spoon, obstacles=Obstacles.of(np.zeros((0, 3))), q0=q, record_capacity=1)
        sim.step()
        assert sim.snapshot().self_d.min() > 0.05  # 58 mm or more at both


# --------------------------------------------------------------------------- the patient
def test_patient_sizes_are_the_cited_table() -> None:
    assert {k: round(v * 1000) for k, (v, _) in pt.ANTHROPOMETRY.items()} == ANSUR_II_MEN_MEAN_MM
    size = {k: v / 1000 for k, v in ANSUR_II_MEN_MEAN_MM.items()}
    sp = {s.name: s for s in pt.patient_spheres()}
    assert len(sp) == 22
    c = {k: np.array(s.centre) for k, s in sp.items()}
    assert sp["cranium_front"].radius == sp["cranium_back"].radius == size["head_breadth"] / 2
    span = np.linalg.norm(c["cranium_front"] - c["cranium_back"]) + 2 * sp["cranium_front"].radius
    assert span == pytest.approx(size["head_length"], abs=1e-12)
    assert sp["face"].radius == size["bizygomatic_breadth"] / 2
    assert_allclose(c["face"] + sp["face"].radius * pt.FORWARD, pt.lips(), atol=1e-12)  # its front is the lips
    assert sp["neck"].radius == pytest.approx(size["neck_circumference"] / (2 * math.pi), abs=1e-15)
    trunk = [s for k, s in sp.items() if k.startswith("trunk")]
    assert len(trunk) == 6 and {s.radius for s in trunk} == {size["chest_depth"] / 2}
    ys = [s.centre[1] for s in trunk]
    assert max(ys) - min(ys) + size["chest_depth"] == pytest.approx(size["chest_breadth"], abs=1e-12)
    seat = pt.seat_z()
    assert c["cranium_front"][2] + sp["cranium_front"].radius - seat == pytest.approx(size["sitting_height"], abs=1e-12)
    top = max(s.centre[2] + s.radius for s in trunk)
    assert top - seat == pytest.approx(size["acromion_height_sitting"], abs=1e-12)
    r_arm = size["biceps_circumference_flexed"] / (2 * math.pi)
    for side in ("left", "right"):
        chain = [sp[f"shoulder_{side}"]] + [sp[f"upper_arm_{side}_{k}"] for k in range(1, 6)]
        assert_allclose([s.radius for s in chain], r_arm, atol=1e-15)
        assert chain[0].centre[2] + r_arm - seat == pytest.approx(size["acromion_height_sitting"], abs=1e-12)
        drop = chain[0].centre[2] + r_arm - chain[-1].centre[2]
        assert drop == pytest.approx(size["acromion_radiale_length"], abs=1e-12)  # acromion to elbow
        gaps = np.diff([s.centre[2] for s in chain])
        assert np.abs(gaps).max() <= r_arm  # a chain dense enough to read as a capsule
    shoulders = np.linalg.norm(c["shoulder_left"] - c["shoulder_right"])
    assert shoulders == pytest.approx(size["biacromial_breadth"], abs=1e-12)
    assert "ANSUR II" in pt.SOURCE and "50th percentile" in pt.SOURCE


def test_mouth_rule_leaves_15_mm_for_any_heading_of_a_level_bowl() -> None:
    """The bowl's capsule (centred half its depth below the rim, level) at the mouth point,
    turned about its normal: 15 mm from the face sphere when it points at the lips, more otherwise."""
    face = next(s for s in pt.patient_spheres() if s.name == "face")
    centre = pt.mouth_point() - desc.SPOON_BOWL_DEPTH / 2 * np.array([0.0, 0.0, 1.0])
    half, r = desc.SPOON_BOWL_LENGTH / 2 - desc.SPOON_BOWL_WIDTH / 2, desc.SPOON_BOWL_WIDTH / 2
    clearances = []
    for psi in np.linspace(0.0, 2 * math.pi, 361):
        u = np.array([math.cos(psi), math.sin(psi), 0.0])
        a, b = centre - half * u, centre + half * u
        f = np.array(face.centre)
        s = np.clip((f - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        clearances.append(np.linalg.norm(f - (a + s * (b - a))) - face.radius - r)
    assert min(clearances) == pytest.approx(math.hypot(face.radius + 0.015 + 0.01, 0.004) - face.radius - r, abs=1e-9)
    assert 0.0150 < min(clearances) < 0.0151 and max(clearances) > 0.019
    assert float(np.linalg.norm(pt.mouth_point() - pt.lips())) == pytest.approx(0.015 + 0.0175, abs=1e-12)


# --------------------------------------------------------------------------- the start
def test_q0_reaches_the_plate_with_the_bowl_level_and_the_wrist_bent(spoon: robot_model.RobotModel) -> None:
    q0 = fs.feeding_q0()
    err, tilt = fs.level_error(spoon, q0)
    assert err < 1e-6 and math.degrees(tilt) < 1e-4  # stored to 1e-6 deg
    assert abs(q0[5]) > math.radians(45)  # joint 6 far from 0: joints 5 and 7 not aligned
    lo, hi = spoon.model.lowerPositionLimit, spoon.model.upperPositionLimit
    assert ((q0 - lo) > math.radians(25)).all() and ((hi - q0) > math.radians(25)).all()
    # damped least squares from 2 deg off lands on the plate, level, to machine precision
    seed = q0 + np.deg2rad([2.0, -2.0, 2.0, -2.0, 2.0, -2.0, 2.0])
    q = fs.solve_q0(spoon, seed)
    err, tilt = fs.level_error(spoon, q)
    assert err < 1e-12 and tilt < 1e-7
    assert np.abs(q - q0).max() < math.radians(3)


# --------------------------------------------------------------------------- the head's motion
def test_head_rotation_is_the_closed_form() -> None:
    pivot = pt.neck_pivot()
    for s in pt.patient_spheres()[:3]:
        m = pt.head_rotation(s.centre)
        for t in (0.0, 1.3, 2.5, 7.9, 16.0):
            R = axis_angle(np.array(pt.TURN.axis), pt.TURN.angle(t)) @ axis_angle(
                np.array(pt.NOD.axis), pt.NOD.angle(t)
            )
            assert_allclose(m.position(t), pivot + R @ (np.array(s.centre) - pivot), atol=1e-14)
            h = 1e-6
            assert_allclose(m.velocity(t), (m.position(t + h) - m.position(t - h)) / (2 * h), atol=1e-9)
    # a quarter period of the nod alone: 10 deg about the left-right axis
    nod_only = Rotation(pt.patient_spheres()[2].centre, tuple(pivot), (pt.NOD,))
    p0 = np.array(pt.patient_spheres()[2].centre) - pivot
    p = nod_only.position(1.0 / (4 * pt.NOD.frequency)) - pivot
    assert math.degrees(math.acos(p @ p0 / (p0 @ p0))) == pytest.approx(10.0, abs=1e-9)
    assert p[1] == pytest.approx(p0[1], abs=1e-15)


def test_patient_motion_moves_the_head_rigidly_and_nothing_else() -> None:
    motion = fs.patient_motion()
    spheres = pt.patient_spheres()
    at0 = motion.at(0.0).centres
    assert_allclose(at0, [s.centre for s in spheres], atol=1e-15)
    for t in (2.5, 4.2, 11.0):
        c = motion.at(t).centres
        head = [k for k, s in enumerate(spheres) if s.name in pt.HEAD]
        rest = [k for k in range(len(spheres)) if k not in head]
        assert_allclose(c[rest], at0[rest], atol=0.0)
        assert np.abs(c[head] - at0[head]).max() > 1e-3
        for i in head:
            assert np.linalg.norm(c[i] - pt.neck_pivot()) == pytest.approx(np.linalg.norm(at0[i] - pt.neck_pivot()))
            for j in head:
                assert np.linalg.norm(c[i] - c[j]) == pytest.approx(np.linalg.norm(at0[i] - at0[j]), abs=1e-12)


def test_rotation_is_validated() -> None:
    with pytest.raises(InvalidParameter, match="axis must be a non-zero vector"):
        Swing((0.0, 0.0, 0.0), 0.1, 0.1)
    with pytest.raises(InvalidParameter, match="amplitude"):
        Swing((0.0, 0.0, 1.0), 4.0, 0.1)
    with pytest.raises(InvalidParameter, match="faster than"):
        Rotation((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (Swing((0.0, 0.0, 1.0), 3.0, 10.0),))


# --------------------------------------------------------------------------- a short feeding run
def test_short_feeding_run_with_the_escape_velocity_meets_the_targets() -> None:
    """Plate to mouth (5.46 s) and a little back: the bowl within 5 mm and 2 deg after the start,
    the patient clear: the arm by 100 mm and more, the bowl by 15 mm at the mouth (the rule)."""
    opts = options_of(cli.build_parser().parse_args(["run", "feeding", "--duration", "6"]))
    spec = fx.matched_v_m(replace(fx.feeding_spec(opts, "ev", 0.0, 1.0, fs.CRUISE_SPEED), duration=6.0), 1.004471)
    assert spec.v_m == pytest.approx(0.418, abs=0.01)
    s = fx.simulate_feeding(spec).summary
    assert s["diverged"] is None and s["simulated_s"] == pytest.approx(6.0)
    assert s["max_tracking_error_after_transient_mm"] < 1.0 < fx.TRACKING_TARGET_MM  # measured 0.69 mm
    assert s["max_orientation_error_after_transient_deg"] < 0.15 < fx.ORIENTATION_TARGET_DEG  # 0.09 deg
    c = s["patient_clearance_mm"]
    assert 15.0 < c["spoon"] < 18.0 and c["closest"]["part"] == "face"  # 16.9 mm at 5.38 s
    assert c["arm"] > 100.0  # 129 mm
    assert s["collisions"] == 0 and s["self_collisions"] == 0 and s["task_scaled_steps"] == 0
    assert all(s["targets_met"].values())


def test_the_papers_v_m_asks_48_times_the_6_2_null_space_speed() -> None:
    opts = options_of(cli.build_parser().parse_args(["run", "feeding"]))
    spec = fx.feeding_spec(opts, "paper", 20.0, 1.0, fs.CRUISE_SPEED)
    speed = fx.start_speed(spec)
    assert speed / fx.reference_speed(opts) == pytest.approx(47.9, abs=0.5)
    assert fx.reference_speed(opts) == pytest.approx(1.004471, abs=1e-6)


# --------------------------------------------------------------------------- the experiment
@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("feeding") / "feeding"
    assert cli.main(["run", "feeding", "--duration", "0.3", "--jobs", "1", "--quiet", "--out", str(out)]) == 0
    return json.loads((out / "summary.json").read_text()), out


def test_experiment_outputs_every_figure_the_issue_asks(experiment: tuple[dict[str, Any], Path]) -> None:
    summary, out = experiment
    labels = [r["label"] for r in summary["runs"]]
    assert labels == [
        "no-avoidance",
        "ev-lambda-1",
        "ev-lambda-0.1",
        "reciprocal",
        "min-distance",
        "squared-distance",
        "cbf-qp",
        "ev-lambda-1-paper-vm",
    ]
    assert (out / "feeding_clearance_errors.png").stat().st_size > 20000
    groups = set(robot_model.load(geometry="fitted", tool="spoon").collision.groups)
    for r in summary["runs"]:
        assert LIMIT_FIELDS <= set(r)
        for key in ("max_tracking_error_mm", "max_orientation_error_deg", "collisions", "self_collisions"):
            assert isinstance(r[key], int | float)
        c = r["patient_clearance_mm"]
        assert set(c["per_link"]) == groups and len(c["per_part"]) == 22
        assert c["min"] == min(c["per_link"].values()) == min(c["per_part"].values())
        assert r["distance_mm"]["spoon"]["patient"]["min"] == c["spoon"]
        assert (r["geometry"], r["limit_avoidance"], r["scene"]) == ("fitted", "on", "feeding")
        header = (out / "csv" / f"{r['label']}.csv").read_text().splitlines()[0].split(",")
        assert "d_spoon_patient_mm" in header and not any("obstacle" in h for h in header)
    speeds = {r["label"]: r["initial_null_space_speed"] for r in summary["runs"]}
    for label in ("ev-lambda-1", "ev-lambda-0.1", "reciprocal", "min-distance", "squared-distance"):
        assert speeds[label] == pytest.approx(summary["params"]["reference_null_space_speed"], abs=1e-5)
    assert speeds["no-avoidance"] == 0.0 and speeds["ev-lambda-1-paper-vm"] > 40.0
    assert [row["run"] for row in summary["table"]] == labels
    assert summary["params"]["patient"]["mouth_gap_m"] == 0.015 and summary["params"]["plate"]["obstacle"] is False


def test_run_all_leaves_feeding_to_itself() -> None:
    assert "feeding" not in RUN_ALL and len(RUN_ALL) == 6


def test_feeding_start_speed_is_the_matching_modules() -> None:
    opts = options_of(cli.build_parser().parse_args(["run", "feeding"]))
    spec = fx.feeding_spec(opts, "x", 1.0, 0.1, fs.CRUISE_SPEED)
    motion = spec.obstacle_motion
    assert motion is not None
    robot = fx.feeding_robot()
    direct = initial_null_space_speed(robot, fx._sim_params(spec), motion.at(0.0), fs.feeding_q0())
    assert fx.start_speed(spec) == direct > 0.0


# --------------------------------------------------------------------------- the page's preset
def test_page_preset_is_the_feeding_scene(spoon: robot_model.RobotModel) -> None:
    from app.core.scenes import SCENES
    from app.core.settings import Settings
    from app.core.simcore import SimCore

    scene = SCENES["feeding"]
    st = scene.setup
    assert st.tool == "spoon" and st.orientation == "level" and st.tool_direction == desc.SPOON_BOWL_NORMAL
    assert_allclose(st.q0(), fs.feeding_q0(), atol=0.0)
    assert_allclose(st.path, [pt.plate_point(), pt.mouth_point()], atol=1e-15)
    spheres = pt.patient_spheres()
    assert [o.centre for o in scene.obstacles] == [s.centre for s in spheres]
    assert [o.radius for o in scene.obstacles] == [s.radius for s in spheres]
    assert [o.label for o in scene.obstacles if o.motion is not None] == list(pt.HEAD)
    assert {p.name for p in st.props} == {"table", "plate"}
    # the page's v_m is the experiment's matched lambda = 0.1 m value, rounded
    settings = dict(st.settings)
    opts = options_of(cli.build_parser().parse_args(["run", "feeding"]))
    spec = fx.feeding_spec(opts, "x", 0.0, settings["length_scale"], fs.CRUISE_SPEED)
    matched = fx.matched_v_m(spec, fx.reference_speed(opts)).v_m
    assert settings["v_m"] == fs.PAGE_V_M and abs(fs.PAGE_V_M / matched - 1.0) < 0.05  # 13 vs 12.9 m/s
    # the core of that scene: the line along the path, the head moving in the simulation
    values = Settings(task=scene.task, **settings)
    with pytest.raises(InvalidParameter, match="needs the arm with the spoon"):
        SimCore(robot_model.load(), values, scene.obstacles, setup=st)
    core = SimCore(spoon, values, scene.obstacles, setup=st)
    assert core.main.params.controller.orientation == "level" and core.main.params.controller.limits == "on"
    assert_allclose(core.main.q, fs.feeding_q0(), atol=0.0)
    assert core.path() == st.path
    core.run_steps(2000)
    seen = core.main.obstacles.centres
    head = [k for k, o in enumerate(scene.obstacles) if o.motion is not None]
    moved = np.linalg.norm(seen[head] - np.array([scene.obstacles[k].centre for k in head]), axis=1)
    assert (moved > 1e-3).all()  # followed through the page's feed, 67 ms behind the script
    scripted = np.array([scene.obstacles[k].at(core.main.t) for k in head])
    assert np.abs(seen[head] - scripted).max() < 2e-3
    assert core.stats.max_error < 0.005 and 0.0 < core.stats.max_tilt < math.radians(2.0)
    assert core.summary(1.0)["tool"] == "spoon"
