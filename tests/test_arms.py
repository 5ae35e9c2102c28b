"""Any serial arm: a URDF written from a published DH table, the Panda and the xArm7, and the refusals."""

from __future__ import annotations

import math
import os
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
import trimesh
import yourdfpy
from numpy.testing import assert_allclose

from robot import arms, fit
from robot.collision import Primitive
from robot.errors import InvalidParameter
from robot.model import RobotModel
from robot.sim import Simulation
from robot.trajectory import Line

# KUKA LBR iiwa 14 R820, standard DH (as published for the arm): a = 0.
IIWA_D = (0.36, 0.0, 0.42, 0.0, 0.4, 0.0, 0.126)
IIWA_ALPHA = (-math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, math.pi / 2, 0.0)
IIWA_LIMIT_DEG = (170, 120, 170, 120, 170, 120, 175)
IIWA_SPEED_DEG = (85, 85, 100, 75, 130, 135, 135)
IIWA_EFFORT = (320, 320, 176, 176, 110, 40, 40)
TOOL_OFFSET = (0.01, -0.02, 0.05)


def _link(name: str, visual: bool = True) -> str:
    geom = '<visual><geometry><cylinder radius="0.06" length="0.12"/></geometry></visual>' if visual else ""
    return (
        f'<link name="{name}">{geom}<inertial><mass value="2"/>'
        '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>'
    )


def _joint(
    name: str,
    parent: str,
    child: str,
    xyz: tuple[float, ...],
    rpy: tuple[float, ...],
    kind: str = "revolute",
    lim: float = 2.0,
) -> str:
    limit = f'<limit lower="{-lim}" upper="{lim}" velocity="1.5" effort="100"/>' if kind != "fixed" else ""
    axis = '<axis xyz="0 0 1"/>' if kind != "fixed" else ""
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{" ".join(map(repr, xyz))}" rpy="{" ".join(map(repr, rpy))}"/>{axis}{limit}</joint>'
    )


def iiwa_urdf(path: Path) -> Path:
    """The DH table as a URDF: joint i+1's origin is Tz(d_i) Tx(a_i) Rx(alpha_i) in link i."""
    parts = [_link("base_link")]
    for i in range(7):
        parent = "base_link" if i == 0 else f"link_{i}"
        xyz, rpy = (
            ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) if i == 0 else ((0.0, 0.0, IIWA_D[i - 1]), (IIWA_ALPHA[i - 1], 0, 0))
        )
        lim = math.radians(IIWA_LIMIT_DEG[i])
        parts += [_link(f"link_{i + 1}"), _joint(f"joint_{i + 1}", parent, f"link_{i + 1}", xyz, rpy, lim=lim)]
        parts[-1] = parts[-1].replace(
            'velocity="1.5" effort="100"', f'velocity="{math.radians(IIWA_SPEED_DEG[i])}" effort="{IIWA_EFFORT[i]}"'
        )
    parts += [
        _link("flange", visual=False),
        _joint("flange_joint", "link_7", "flange", (0.0, 0.0, IIWA_D[6]), (IIWA_ALPHA[6], 0, 0), "fixed"),
    ]
    path.write_text('<robot name="iiwa14">' + "".join(parts) + "</robot>")
    return path


def dh_tip(q: np.ndarray) -> np.ndarray:
    """Independent product T = prod Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i), then the tool offset."""
    T = np.eye(4)
    for i in range(7):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(IIWA_ALPHA[i]), math.sin(IIWA_ALPHA[i])
        T = T @ np.array(
            [[ct, -st * ca, st * sa, 0.0], [st, ct * ca, -ct * sa, 0.0], [0, sa, ca, IIWA_D[i]], [0, 0, 0, 1]]
        )
    off = np.eye(4)
    off[:3, 3] = TOOL_OFFSET
    return T @ off


@pytest.fixture(scope="module")
def iiwa(tmp_path_factory: pytest.TempPathFactory) -> RobotModel:
    path = iiwa_urdf(tmp_path_factory.mktemp("iiwa") / "iiwa14.urdf")
    return arms.load_arm(path, tool_frame="flange", tool_offset=TOOL_OFFSET, q0={"joint_2": 0.5, "joint_4": -1.0})


def test_urdf_from_the_iiwa_dh_table_has_the_dh_product_kinematics(iiwa: RobotModel) -> None:
    rng = np.random.default_rng(3)
    data = iiwa.model.createData()
    lo, hi = iiwa.model.lowerPositionLimit, iiwa.model.upperPositionLimit
    for q in rng.uniform(lo, hi, size=(50, 7)):
        pin.framesForwardKinematics(iiwa.model, data, q)
        T = dh_tip(q)
        assert_allclose(data.oMf[iiwa.tool_frame_id].translation, T[:3, 3], atol=1e-9)
        assert_allclose(data.oMf[iiwa.tool_frame_id].rotation, T[:3, :3], atol=1e-9)


def test_iiwa_limits_q0_and_reach_come_from_the_urdf(iiwa: RobotModel) -> None:
    assert_allclose(iiwa.model.upperPositionLimit, np.radians(IIWA_LIMIT_DEG), atol=1e-12)
    assert_allclose(iiwa.model.velocityLimit, np.radians(IIWA_SPEED_DEG), atol=1e-12)
    assert_allclose(iiwa.model.effortLimit, IIWA_EFFORT, atol=1e-12)
    assert_allclose(iiwa.locked_q, [0, 0.5, 0, -1.0, 0, 0, 0], atol=0)
    # the reach ball bounds the tip in every configuration: the joint-to-joint offsets and joint 7 to the tip
    rng = np.random.default_rng(4)
    for q in rng.uniform(-3, 3, size=(200, 7)):
        tip = dh_tip(q)[:3, 3]
        assert np.linalg.norm(tip - iiwa.reach_centre) <= iiwa.reach + 1e-12
    assert_allclose(iiwa.reach_centre, 0.0, atol=0)  # joint 1 at the base origin
    tool_in_joint_7 = np.array(TOOL_OFFSET) + np.array([0.0, 0.0, IIWA_D[6]])  # alpha_7 = 0
    assert_allclose(iiwa.reach, sum(IIWA_D[:6]) + np.linalg.norm(tool_in_joint_7), atol=1e-12)


def test_simulation_runs_the_iiwa_unchanged_and_tracks_a_line(iiwa: RobotModel) -> None:
    sim = Simulation(iiwa, record_capacity=2000)
    data = iiwa.model.createData()
    pin.framesForwardKinematics(iiwa.model, data, sim.q)
    x0 = data.oMf[iiwa.tool_frame_id].translation.copy()
    sim.trajectory = Line((float(x0[0]), float(x0[1]), float(x0[2])), length=0.05, speed=0.1, ramp=0.3)
    sim.run(1.5)
    pin.framesForwardKinematics(iiwa.model, data, sim.q)
    goal = x0 + np.array([-0.05, 0.0, 0.0])
    assert np.linalg.norm(data.oMf[iiwa.tool_frame_id].translation - goal) < 1e-3
    assert np.linalg.norm(sim.q - sim.q_init) > 0.01  # the arm moved to get there


ENCLOSE_TOLERANCE = 0.003
"""The fitted geometry must cover the visual meshes to within this [m] (issue #15)."""


@pytest.mark.parametrize("name", ["panda", "xarm7"])
def test_fitted_geometry_encloses_the_visual_meshes(name: str) -> None:
    """Every visual vertex, loaded by trimesh and placed by yourdfpy from the original URDF (an
    independent loader and forward kinematics), lies within 3 mm of its link's primitives,
    placed by Pinocchio, at seeded random configurations."""
    rob = arms.load_arm(name)
    spec = arms.preset(name)
    share = str(spec.package_dirs[0])
    urdf = yourdfpy.URDF.load(
        str(spec.urdf), filename_handler=lambda fname: f"{share}/{fname.removeprefix('package://')}"
    )
    full_names = list(pin.buildModelFromUrdf(str(spec.urdf)).names)[1:]  # locked_q's order
    index = [full_names.index(n) for n in urdf.actuated_joint_names]
    data = rob.model.createData()
    rng = np.random.default_rng(5)
    lo, hi = rob.model.lowerPositionLimit, rob.model.upperPositionLimit
    worst = -np.inf
    for q in [arms_q0(rob), *rng.uniform(lo, hi, size=(2, rob.nv))]:
        q_full = rob.locked_q.copy()
        q_full[list(rob.active_joints)] = q
        urdf.update_cfg(q_full[index])
        pin.forwardKinematics(rob.model, data, q)
        for node in urdf.scene.graph.nodes_geometry:
            T, geom = urdf.scene.graph.get(node)
            link = urdf.scene.graph.transforms.parents[node]
            v = trimesh.transform_points(np.asarray(urdf.scene.geometry[geom].vertices, float), T)
            prims = [p for p in rob.collision.primitives if p.group == link]
            assert prims, f"link {link} has no primitive"
            worst = max(worst, float(fit.excess(v, [world(p, data) for p in prims]).max()))
    assert worst <= ENCLOSE_TOLERANCE


def arms_q0(rob: RobotModel) -> np.ndarray:
    return rob.locked_q[list(rob.active_joints)]


def world(p: Primitive, data: pin.Data) -> fit.FittedPrimitive:
    """A primitive placed in the world by its joint's pose."""
    M = data.oMi[p.joint]
    c = M.act(np.array(p.centre))
    a = M.rotation @ np.array(p.axis)
    return fit.FittedPrimitive("w", "w", tuple(c), tuple(a), p.half_length, p.radius)


def _arm_urdf(tmp: Path, joints: list[tuple[str, str, str, str]], mesh: str | None = None) -> Path:
    """A small URDF: ``joints`` as (name, parent, child, type), 0.2 m apart along z."""
    links = {"base"} | {c for _, _, c, _ in joints}
    visual = f'<visual><geometry><mesh filename="{mesh}"/></geometry></visual>' if mesh else None
    parts = [
        _link(n) if visual is None else _link(n, visual=False).replace("<inertial>", visual + "<inertial>")
        for n in sorted(links)
    ]
    parts += [_joint(n, p, c, (0.0, 0.0, 0.2), (0.0, 0.0, 0.0), kind) for n, p, c, kind in joints]
    path = tmp / "arm.urdf"
    path.write_text('<robot name="arm">' + "".join(parts) + "</robot>")
    return path


def _serial(n: int, kind: str = "revolute") -> list[tuple[str, str, str, str]]:
    return [(f"j{i}", "base" if i == 0 else f"l{i - 1}", f"l{i}", kind) for i in range(n)]


@pytest.mark.parametrize(
    ("joints", "reason"),
    [
        ([*_serial(4), ("jb", "l1", "b0", "revolute")], "not a serial chain: after joint 'j1' the tree branches"),
        (_serial(5, "prismatic"), "no revolute joints on the chain (found prismatic)"),
        (_serial(3), "the chain has 3 free joints, fewer than the 4 the task needs"),
        ([*_serial(4), ("jp", "l3", "l4", "prismatic")], "joint 'jp' is prismatic; only revolute joints"),
        ([*_serial(4), ("jc", "l3", "l4", "continuous")], "joint 'jc' is continuous"),
    ],
)
def test_an_arm_the_project_cannot_use_is_refused_with_the_reason(
    tmp_path: Path, joints: list[tuple[str, str, str, str]], reason: str
) -> None:
    with pytest.raises(InvalidParameter, match=re.escape(reason)):
        arms.load_arm(_arm_urdf(tmp_path, joints))


def test_missing_meshes_missing_files_and_unknown_names_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InvalidParameter, match=r"meshes missing: link '\w+' draws 'gone/part.stl'"):
        arms.load_arm(_arm_urdf(tmp_path, _serial(5), mesh="gone/part.stl"))
    with pytest.raises(InvalidParameter, match="no URDF file at"):
        arms.load_arm(tmp_path / "none.urdf")
    (tmp_path / "bad.urdf").write_text("<robot><link name='a'></robot>")
    with pytest.raises(InvalidParameter, match="is not valid XML"):
        arms.load_arm(tmp_path / "bad.urdf")
    (tmp_path / "sdf.urdf").write_text("<sdf/>")
    with pytest.raises(InvalidParameter, match=r"is not a URDF \(its root is <sdf>"):
        arms.load_arm(tmp_path / "sdf.urdf")
    with pytest.raises(
        InvalidParameter, match=re.escape("robot must be one of lwa4, panda, xarm7 or a PATH.urdf, got 'ur5'")
    ):
        arms.load_arm("ur5")
    good = _arm_urdf(tmp_path, _serial(5))
    with pytest.raises(InvalidParameter, match="tool_frame: the URDF has no link or frame 'hand'"):
        arms.load_arm(good, tool_frame="hand")
    with pytest.raises(InvalidParameter, match="q0: the URDF has no joint named 'j9'"):
        arms.load_arm(good, q0={"j9": 0.1})
    # the branching tree becomes usable once the chain's end is named: the branch is locked
    branched = _arm_urdf(tmp_path, [*_serial(5), ("jb", "l1", "b0", "revolute")])
    rob = arms.load_arm(branched, chain_end="l4")
    assert rob.nv == 5 and rob.locked_q.shape == (6,) and rob.active_joints == (0, 1, 2, 3, 4)


# ---------------------------------------------------------------------------- the Panda in the page
CHROMIUM = Path("/usr/bin/chromium")
BROWSER_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]


def _frames(page: Any, n: int = 2) -> None:
    f0 = page.evaluate("window.__viserTestpoints.rendererInfo.render.frame")
    page.wait_for_function(f"window.__viserTestpoints.rendererInfo.render.frame >= {f0 + n}", timeout=30000)


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists() and not os.environ.get("CI"), reason="Chromium is not at /usr/bin/chromium")
def test_serve_robot_panda_draws_the_panda(tmp_path: Path) -> None:
    """``lwa4-avoid serve --robot panda``: every Panda link in the page, the drawn arm covering
    part of the view (screenshot with the arm shown minus the same view with it hidden).
    ``LWA4_SCREENSHOT_DIR=docs/screenshots`` keeps the picture as ``panda.png``."""
    from PIL import Image
    from playwright.sync_api import sync_playwright

    from app import cli
    from app.core import robot_arg
    from app.server import App, options_from_args

    args = cli.build_parser().parse_args(["serve", "--robot", "panda", "--port", "0", "--export-dir", str(tmp_path)])
    app = App(options_from_args(args), robot=robot_arg.load(args.robot, args.geometry)).start()
    shots = Path(os.environ.get("LWA4_SCREENSHOT_DIR") or tmp_path)
    try:
        assert app.session.robot.arm == "panda" and app.session.robot.nv == 7
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=BROWSER_ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(f"http://127.0.0.1:{app.port}/")
            page.wait_for_function("window.__viserTestpoints && window.__viserTestpoints.rendererInfo", timeout=30000)
            hand = "/arm/visual/" + "/".join([f"panda_link{k}" for k in range(1, 9)] + ["panda_hand"])
            page.wait_for_function(f"!!window.__viserMutable.nodeRefFromName[{hand!r}]", timeout=60000)
            _frames(page)
            # the software-rendering notice, in the way of the picture: hidden by a style rule (removing
            # the nodes or racing its close button made React tear the page down)
            page.add_style_tag(content=".mantine-Notification-root { display: none !important; }")
            page.mouse.move(200, 200)
            time.sleep(1.0)
            shots.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(shots / "panda.png"))
            app.session.view.arm.set_visible(False)
            time.sleep(0.5)
            _frames(page)
            page.screenshot(path=str(tmp_path / "no-arm.png"))
            browser.close()
        shown, hidden = (np.asarray(Image.open(f).convert("L"), dtype=int)[:, :950]
                         for f in (shots / "panda.png", tmp_path / "no-arm.png"))  # fmt: skip
        assert (np.abs(shown - hidden) > 30).sum() > 5000, "the Panda is not drawn"
    finally:
        assert app.close(timeout=1.0)
