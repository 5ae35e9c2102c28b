"""The 3D scene: the arm (and its ghost), capsules, obstacles, task path, distance pairs, props.

Nodes are created once (obstacle nodes when obstacles are added or removed, the arm when a
scene needs the arm with another tool, props when a scene brings them); every frame only sends
poses, colours and the pair segments, inside ``server.atomic()``. Only the scene updater
thread calls :meth:`SceneView.update`. The arm is drawn from the URDF its model was loaded from
(``RobotModel.urdf_path``: with the spoon, the spoon is part of it), and its capsules are the
model's own collision primitives, each with its radius and length.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import trimesh
import viser
import yourdfpy
from viser import transforms as tf
from viser.extras import ViserUrdf

from app.core.scenes import Obstacle, Prop
from app.sim_thread import Published
from robot.distances import segment_endpoints
from robot.model import RobotModel
from robot.sim import Snapshot

FloatArray = npt.NDArray[np.float64]

OBSTACLE_RGB = (240, 140, 30)
"""Obstacle colour while clear."""
COLLISION_RGB = (220, 20, 20)
"""Obstacle and pair colour in collision."""
SAFE_RGB = np.array([40, 190, 80])
DANGER_RGB = np.array([230, 40, 30])
GHOST_RGBA = (0.35, 0.55, 1.0, 0.35)
SELF_RGB = (170, 60, 200)
"""Colour of the closest-point segments of the self-collision pairs (red when touching)."""
"""Colour and opacity of the compare-mode ghost arm."""
POINT_OBSTACLE_DRAW_RADIUS = 0.02
"""Drawn radius of a point obstacle (radius 0) [m]."""
SPHERE_OFFSET_RESEND = 1e-5
"""Change of a sphere's offset from its gizmo below which it is not resent [m]."""
GIZMO_SCALE = 0.12
"""Size of an obstacle's drag handle."""
LABELLED_GIZMO_SCALE = 0.05
"""Size of the drag handle of a named body part (a scene's patient: 22 handles would hide it)."""
ESCAPE_ARROW_LENGTH = 0.08
"""Drawn length of an escape vector whose speed equals the escape velocity at d_ref [m]."""


def wxyz_from_z(axis: FloatArray) -> FloatArray:
    """Quaternion ``(w, x, y, z)`` rotating the z axis onto ``axis``."""
    n = float(np.linalg.norm(axis))
    if n < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    a = axis / n
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ a)
    if c < -1 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])
    v = np.cross(z, a)
    q = np.array([1.0 + c, v[0], v[1], v[2]])
    return q / np.linalg.norm(q)


def distance_rgb(d: FloatArray, influence: float) -> npt.NDArray[np.uint8]:
    """Colour from safe (green, d >= influence) to danger (red, d <= 0), ``(n, 3)`` uint8."""
    s = np.clip(np.asarray(d, dtype=float) / max(influence, 1e-9), 0.0, 1.0)[:, None]
    rgb = DANGER_RGB * (1 - s) + SAFE_RGB * s
    rgb[np.asarray(d) <= 0.0] = COLLISION_RGB
    return rgb.astype(np.uint8)


def pair_geometry(
    snap: Snapshot, influence: float, speed_of: Callable[[FloatArray], FloatArray], s_ref: float
) -> tuple[FloatArray, npt.NDArray[np.uint8], FloatArray, int]:
    """Closest-point segments and escape arrows of the pairs within ``influence``.

    Returns:
        ``(segments (n, 2, 3), colours (n, 3), arrows (n, 2, 3), n_collisions)`` [m].
    """
    d = snap.d
    if d.size == 0:
        z = np.zeros((0, 2, 3))
        return z, np.zeros((0, 3), np.uint8), z, 0
    li, oi = np.nonzero(d < influence)
    dd = d[li, oi]
    p_link = snap.p_link[li, oi]
    u = snap.u[li, oi]
    # The obstacle end of the segment: on its surface along u (its centre when penetrating).
    p_obs = p_link - np.maximum(dd, 0.0)[:, None] * u
    seg = np.stack([p_obs, p_link], axis=1)
    speed = speed_of(dd)
    length = np.clip(ESCAPE_ARROW_LENGTH * speed / max(s_ref, 1e-12), 0.005, 0.25)
    arrows = np.stack([p_link, p_link + length[:, None] * u], axis=1)
    return seg, distance_rgb(dd, influence), arrows, int((dd <= 0).sum())


def _matte(urdf: yourdfpy.URDF) -> None:
    """Give every visual mesh a non-metallic PBR material of its URDF colour.

    yourdfpy stores URDF material colours as plain face colours; glTF (what viser sends to the
    browser) then defaults to ``metallicFactor = 1``, and a fully metallic surface renders
    almost black without an environment map. A matte material keeps the LWA4's light-grey
    modules light grey.
    """
    assert urdf.scene is not None
    for mesh in urdf.scene.geometry.values():
        rgba = np.asarray(mesh.visual.face_colors[0], dtype=np.uint8)
        mesh.visual = trimesh.visual.TextureVisuals(
            material=trimesh.visual.material.PBRMaterial(baseColorFactor=rgba, metallicFactor=0.0, roughnessFactor=0.55)
        )


def quat_mul_wxyz(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product of two quaternions ``(w, x, y, z)``."""
    wa, va, wb, vb = a[0], a[1:], b[0], b[1:]
    return np.concatenate([[wa * wb - va @ vb], wa * vb + wb * va + np.cross(va, vb)])


class JointPoses:
    """The drawn arm's joint frames from ``q`` in closed form.

    viser's ``ViserUrdf.update_cfg`` walks yourdfpy's scene graph for every joint, fixed ones
    included, and resends each frame's rotation and position: about 3 ms a frame for the
    LWA4, the largest share of a session's scene update. A revolute joint's frame only turns:
    its rotation is the joint origin's times the rotation by ``q_i`` about the joint axis, its
    position the origin's, fixed. So only the rotations of the moving joints are sent.
    ``supported`` is False (and ``update_cfg`` is used) for a URDF with other joint types or
    mimic joints.

    Args:
        urdf: The drawn arm (its joint frames as created by viser).
    """

    def __init__(self, urdf: ViserUrdf) -> None:
        model = urdf._urdf
        names = list(model.actuated_joint_names)
        urdf.update_cfg(np.zeros(len(names)))  # every frame's position (and fixed rotation) once
        self.moving: list[tuple[viser.SceneNodeHandle, FloatArray, FloatArray, int]] = []
        self.supported = True
        for joint, frame in zip(urdf._joint_map_values, urdf._joint_frames, strict=True):
            if joint.type == "fixed":
                continue
            if joint.type not in ("revolute", "continuous") or joint.mimic is not None or joint.name not in names:
                self.supported = False
                return
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=float)
            axis = np.asarray(joint.axis, dtype=float)
            w0 = tf.SO3.from_matrix(origin[:3, :3]).wxyz
            self.moving.append(
                (frame, np.asarray(w0, dtype=float), axis / np.linalg.norm(axis), names.index(joint.name))
            )

    def update(self, q: FloatArray) -> None:
        """Send the moving joints' rotations for configuration ``q`` [rad] (URDF joint order)."""
        for frame, w0, axis, i in self.moving:
            half = 0.5 * float(q[i])
            frame.wxyz = quat_mul_wxyz(w0, np.concatenate([[np.cos(half)], np.sin(half) * axis]))


class _Arm:
    """One drawn arm: the URDF meshes and its collision primitives (capsules and spheres)."""

    def __init__(
        self, server: viser.ViserServer | viser.ClientHandle, robot: RobotModel, root: str, ghost: bool
    ) -> None:
        path = robot.urdf_path
        urdf = yourdfpy.URDF.load(str(path), mesh_dir=str(Path(path).parent), build_collision_scene_graph=False)
        if not ghost:
            _matte(urdf)
        self.root = server.scene.add_frame(root, show_axes=False)
        self.urdf = ViserUrdf(server, urdf, root_node_name=root, mesh_color_override=GHOST_RGBA if ghost else None)
        self.poses = JointPoses(self.urdf)
        self.robot = robot
        self.data = robot.model.createData()  # this thread's own pin.Data
        self.capsules = []
        for k, prim in enumerate(robot.collision.primitives):
            if prim.half_length > 0.0:
                mesh = trimesh.creation.capsule(height=2 * prim.half_length, radius=prim.radius, count=[12, 12])
            else:
                mesh = trimesh.creation.icosphere(subdivisions=2, radius=max(prim.radius, 1e-3))
            self.capsules.append(
                server.scene.add_mesh_simple(
                    f"/capsules{'_ghost' if ghost else ''}/{k}",
                    mesh.vertices,
                    mesh.faces,
                    color=(120, 170, 255) if ghost else (60, 200, 230),
                    opacity=0.3,
                    visible=False,
                )
            )

    def update(self, q: FloatArray, show_capsules: bool) -> None:
        if self.poses.supported:
            self.poses.update(q)
        else:
            self.urdf.update_cfg(q)
        if show_capsules:
            pin.forwardKinematics(self.robot.model, self.data, q)
            a, b = segment_endpoints(self.data, self.robot)
            for k, h in enumerate(self.capsules):
                h.position = 0.5 * (a[k] + b[k])
                h.wxyz = wxyz_from_z(b[k] - a[k])
        for h in self.capsules:
            h.visible = show_capsules

    def set_visible(self, visible: bool) -> None:
        self.root.visible = visible

    def remove(self) -> None:
        """Take the arm's nodes out of the scene (the URDF under its root, the capsules)."""
        self.root.remove()
        for h in self.capsules:
            h.remove()


class SceneView:
    """Creates the scene once and sends per-frame updates.

    Args:
        server: The viser server (every client sees the scene) or one client (its own scene).
        robot: Loaded full model (for the capsules' forward kinematics).
        on_obstacle_moved: Called ``(uid, centre)`` when the user drags an obstacle.
        on_target_moved: Called with the new goal when the user drags the target.
    """

    def __init__(
        self,
        server: viser.ViserServer | viser.ClientHandle,
        robot: RobotModel,
        on_obstacle_moved: Callable[[int, tuple[float, float, float]], None],
        on_target_moved: Callable[[tuple[float, float, float]], None],
    ) -> None:
        self.server = server
        self.robot = robot
        self._on_obstacle_moved = on_obstacle_moved
        scene = server.scene
        scene.configure_environment_map(None)  # the HDRI makes software rendering crawl
        scene.configure_default_lights(True, cast_shadow=False)
        scene.add_light_ambient("/lights/ambient", intensity=0.8)
        scene.set_up_direction("+z")
        scene.add_grid("/ground", width=2.0, height=2.0, cell_size=0.1, section_size=0.5, plane="xy")
        self._arm_lock = threading.Lock()  # a scene switch (GUI thread) replaces the arms the updater draws
        self.arm = _Arm(server, robot, "/arm", ghost=False)
        self.ghost = _Arm(server, robot, "/ghost", ghost=True)
        self.ghost.set_visible(False)
        self._props: list[viser.MeshHandle] = []
        self.path = scene.add_line_segments(
            "/task/path", np.zeros((1, 2, 3)), (90, 90, 230), thickness=0.004, visible=False
        )
        self.desired = scene.add_icosphere("/task/desired", radius=0.012, color=(60, 60, 230))
        self.target = scene.add_transform_controls(
            "/task/target", scale=0.15, disable_rotations=True, visible=False, depth_test=False
        )
        scene.add_icosphere("/task/target/marker", radius=0.02, color=(60, 60, 230), opacity=0.6)

        @self.target.on_update
        def _(_: viser.TransformControlsEvent) -> None:
            p = self.target.position
            on_target_moved((float(p[0]), float(p[1]), float(p[2])))

        self.segments = scene.add_line_segments(
            "/pairs/segments", np.zeros((1, 2, 3)), (0, 0, 0), thickness=0.004, visible=False
        )
        self.arrows = scene.add_arrows(
            "/pairs/escape",
            np.zeros((1, 2, 3)),
            (250, 200, 0),
            shaft_radius=0.003,
            head_radius=0.008,
            head_length=0.015,
            visible=False,
        )
        self.ghost_segments = scene.add_line_segments(
            "/pairs/ghost_segments", np.zeros((1, 2, 3)), (0, 0, 0), thickness=0.002, visible=False
        )
        self.self_segments = scene.add_line_segments(
            "/pairs/self", np.zeros((1, 2, 3)), SELF_RGB, thickness=0.004, visible=False
        )
        self._nodes_lock = threading.Lock()  # GUI threads add/remove, the updater recolours
        self._obstacle_nodes: dict[int, tuple[viser.TransformControlsHandle, viser.IcosphereHandle]] = {}
        self._obstacle_radius: dict[int, float] = {}
        self._colliding: dict[int, bool] = {}
        self._sphere_offset: dict[int, FloatArray] = {}
        self._task_key: object = None

    # ------------------------------------------------------------------ arm and props
    def set_robot(self, robot: RobotModel) -> None:
        """Draw another arm (another tool): its URDF and its primitives, main and ghost."""
        with self._arm_lock:
            self.arm.remove()
            self.ghost.remove()
            self.robot = robot
            self.arm = _Arm(self.server, robot, "/arm", ghost=False)
            self.ghost = _Arm(self.server, robot, "/ghost", ghost=True)
            self.ghost.set_visible(False)

    def set_props(self, props: tuple[Prop, ...]) -> None:
        """Replace the drawn props (a table, a plate): meshes under ``/props``, not obstacles."""
        for h in self._props:
            h.remove()
        self._props = []
        for prop in props:
            if prop.shape == "box":
                mesh = trimesh.creation.box(extents=prop.size)
            else:
                mesh = trimesh.creation.cylinder(radius=prop.size[0], height=prop.size[1], sections=48)
            self._props.append(
                self.server.scene.add_mesh_simple(
                    f"/props/{prop.name}", mesh.vertices, mesh.faces, color=prop.rgb, position=prop.centre
                )
            )

    # ------------------------------------------------------------------ obstacles
    def sync_obstacles(self, items: list[tuple[int, Obstacle]]) -> None:
        """Create, remove, move or resize obstacle nodes to match ``items`` ``[(uid, obstacle)]``."""
        with self._nodes_lock:
            self._sync_obstacles(items)

    def _sync_obstacles(self, items: list[tuple[int, Obstacle]]) -> None:
        wanted = dict(items)
        for uid in list(self._obstacle_nodes):
            if uid not in wanted:
                ctrl, _ = self._obstacle_nodes.pop(uid)
                ctrl.remove()
                self._obstacle_radius.pop(uid, None)
                self._colliding.pop(uid, None)
                self._sphere_offset.pop(uid, None)
        for uid, ob in items:
            if uid not in self._obstacle_nodes:
                ctrl = self.server.scene.add_transform_controls(
                    f"/obstacles/{uid}",
                    scale=LABELLED_GIZMO_SCALE if ob.label else GIZMO_SCALE,
                    disable_rotations=True,
                    depth_test=False,
                    position=ob.centre,
                )
                sphere = self.server.scene.add_icosphere(
                    f"/obstacles/{uid}/sphere",
                    radius=max(ob.radius, POINT_OBSTACLE_DRAW_RADIUS),
                    color=OBSTACLE_RGB,
                    subdivisions=3,
                )
                ctrl.on_update(self._drag_callback(uid, ctrl))
                self._obstacle_nodes[uid] = (ctrl, sphere)
                self._obstacle_radius[uid] = ob.radius
                self._colliding[uid] = False
                self._sphere_offset[uid] = np.zeros(3)
            else:
                ctrl, sphere = self._obstacle_nodes[uid]
                if not np.allclose(ctrl.position, ob.centre, atol=1e-9):
                    ctrl.position = ob.centre
                if self._obstacle_radius[uid] != ob.radius:
                    sphere.radius = max(ob.radius, POINT_OBSTACLE_DRAW_RADIUS)
                    self._obstacle_radius[uid] = ob.radius

    def _drag_callback(self, uid: int, ctrl: viser.TransformControlsHandle) -> Callable[[object], None]:
        def cb(_: object) -> None:
            p = ctrl.position
            self._on_obstacle_moved(uid, (float(p[0]), float(p[1]), float(p[2])))

        return cb

    # ------------------------------------------------------------------ per frame
    def update(
        self, pub: Published, uids: list[int], show_capsules: bool, influence: float, pairs: bool = True
    ) -> None:
        """Send one frame: arm poses, colours, task markers and, if ``pairs``, the pair segments
        and escape arrows (one atomic message batch; the server sends pairs at a lower rate than
        poses, :data:`app.wire.PAIR_HZ`)."""
        with self._arm_lock, self.server.atomic():
            self.arm.update(pub.main.q, show_capsules)
            if pub.ghost is not None:
                self.ghost.set_visible(True)
                self.ghost.update(pub.ghost.q, show_capsules)
            else:
                self.ghost.set_visible(False)
                for h in self.ghost.capsules:
                    h.visible = False
            if pairs:
                self._update_pairs(pub, influence)
            with self._nodes_lock:
                self._colour_obstacles(pub, uids)
                self._place_spheres(pub, uids)
            self.desired.position = pub.main.x_d
            self._update_task(pub)

    def _update_pairs(self, pub: Published, influence: float) -> None:
        """The closest-point segments (obstacle and self pairs) and the escape arrows."""
        settings = pub.settings
        s_ref = float(settings.escape_velocity().escape_speed(np.array([settings.match_distance]))[0])
        main_obj = settings.objective()
        seg, rgb, arrows, _ = pair_geometry(pub.main, influence, main_obj.escape_speed, s_ref)
        self._set_segments(self.segments, seg, rgb)
        if len(arrows):
            self.arrows.points = arrows.astype(np.float32)
            if len(self.arrows.colors) != len(arrows):  # one colour: resent only when the count changes
                self.arrows.colors = np.tile(np.array([[250, 200, 0]], np.uint8), (len(arrows), 1))
        self.arrows.visible = len(arrows) > 0
        near = pub.main.self_d < influence  # self-collision pairs drawn like the obstacle pairs
        self_seg = pub.main.self_points[near]
        rgb_self = np.where((pub.main.self_d[near] <= 0.0)[:, None], COLLISION_RGB, SELF_RGB).astype(np.uint8)
        self._set_segments(self.self_segments, self_seg, rgb_self)
        if pub.ghost is not None:
            gseg, grgb, _, _ = pair_geometry(pub.ghost, influence, main_obj.escape_speed, s_ref)
            self._set_segments(self.ghost_segments, gseg, grgb)
        else:
            self.ghost_segments.visible = False

    @staticmethod
    def _set_segments(handle: viser.LineSegmentsHandle, seg: FloatArray, rgb: npt.NDArray[np.uint8]) -> None:
        if len(seg):
            handle.points = seg.astype(np.float32)
            handle.colors = np.repeat(rgb[:, None, :], 2, axis=1)
        handle.visible = len(seg) > 0

    def _colour_obstacles(self, pub: Published, uids: list[int]) -> None:
        d = pub.main.d
        if pub.ghost is not None and pub.ghost.d.shape == d.shape:
            d = np.minimum(d, pub.ghost.d)
        if d.shape[1] != len(uids):
            return  # obstacles changed after this snapshot; next frame
        hit: npt.NDArray[np.bool_] = np.asarray(np.asarray(d <= 0.0).any(axis=0), dtype=bool)
        for j, uid in enumerate(uids):
            node = self._obstacle_nodes.get(uid)
            if node is None or self._colliding.get(uid) == bool(hit[j]):
                continue
            node[1].color = COLLISION_RGB if hit[j] else OBSTACLE_RGB
            self._colliding[uid] = bool(hit[j])

    def _place_spheres(self, pub: Published, uids: list[int]) -> None:
        """Each sphere where the simulation sees its obstacle (the smoothed centre), its gizmo
        where the user put it: the sphere is the gizmo's child, offset by the difference."""
        centres = pub.main.obstacle_centres
        if len(centres) != len(uids):
            return  # obstacles changed after this snapshot; next frame
        for j, uid in enumerate(uids):
            node = self._obstacle_nodes.get(uid)
            if node is None:
                continue
            ctrl, sphere = node
            offset = centres[j] - np.asarray(ctrl.position, dtype=float)
            if np.abs(offset - self._sphere_offset[uid]).max() > SPHERE_OFFSET_RESEND:
                sphere.position = offset
                self._sphere_offset[uid] = offset

    def _update_task(self, pub: Published) -> None:
        if pub.path != self._task_key:
            self._task_key = pub.path
            if pub.path is not None:
                self.path.points = np.array([pub.path], np.float32)
            self.path.visible = pub.path is not None
        is_target = pub.settings.task == "target"
        if is_target and not self.target.visible:
            self.target.position = pub.goal  # the gizmo appears where the desired point is
        self.target.visible = is_target
