"""Load the LWA4 URDF into Pinocchio with its collision primitives, full or with joints locked.

Two collision geometries (``load(geometry=...)``):

* ``"paper"`` (the default): one capsule of radius ``desc.CAPSULE_RADIUS`` per link segment
  of ``desc.LINK_SEGMENTS``, the reading that reproduces the paper's distances; no self pairs.
* ``"fitted"``: the capsules and spheres :mod:`robot.fit` fitted to the drawn arm, as the
  URDF's collision elements and as Pinocchio loads them (cylinder + end spheres regrouped
  into one capsule by the naming convention of :mod:`robot.meshes`), with the
  self-collision pairs ``desc.FITTED_SELF_PAIRS``.

Two tools (``load(tool=...)``): ``"flange"`` (the default, ``lwa4.urdf``: the tracked point
is the flange, ``desc.TOOL_OFFSET`` along z7) or ``"spoon"`` (``lwa4_spoon.urdf``: the same
arm with a feeding spoon on the flange; the tracked point is the bowl's centre,
``desc.SPOON_FRAME``, and the spoon's two capsules join either geometry as group ``spoon``,
with ``desc.SPOON_SELF_PAIRS`` in the fitted one).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.spatial import ConvexHull

from robot import description as desc
from robot.collision import CollisionModel, Primitive
from robot.errors import InvalidParameter

URDF_PATH = Path(__file__).resolve().parent / "lwa4.urdf"
SPOON_URDF_PATH = URDF_PATH.parent / "lwa4_spoon.urdf"
"""The arm with the feeding spoon on its flange (``python -m robot.meshes`` writes both)."""

Geometry = Literal["paper", "fitted"]
Tool = Literal["flange", "spoon"]
FloatArray = npt.NDArray[np.float64]
GEOMETRIES: tuple[Geometry, ...] = ("paper", "fitted")
"""Names of the collision geometries :func:`load` offers."""
END_TOLERANCE = 1e-9
"""How far a capsule's end sphere may sit from its cylinder's end [m]."""


@dataclass(frozen=True)
class RobotModel:
    """Everything loaded from the URDF that the rest of the library needs.

    Attributes:
        model: Pinocchio kinematic/dynamic model (full or reduced).
        collision_model: The URDF's collision geometry (the fitted primitives: a capsule as a
            cylinder + two spheres, a sphere as a sphere), whichever ``geometry`` is used.
        visual_model: The URDF's visual meshes.
        collision: The primitives the step checks and the self-collision pairs. ``paper``:
            one capsule per link segment, in ``desc.LINK_SEGMENTS`` order, no self pairs;
            ``fitted``: the URDF's collision elements regrouped into capsules and spheres, in
            URDF order, with ``desc.FITTED_SELF_PAIRS``.
        capsule_model: The same primitives as a coal ``GeometryModel``.
        tool_frame_id: Pinocchio frame id of the tracked tool point.
        tool_joint: Joint id that carries the tool point.
        tool_local: Tool point in that joint's frame ``(3,)`` [m].
        reach_centre: Centre of the ball the tool point can reach ``(3,)`` [m].
        reach: Radius of that ball [m].
        locked_q: Full-model configuration used for the locked joints (reduced models) [rad].
        active_joints: 0-based indices (into the full model) of the joints left free.
        geometry: Which collision geometry ``collision`` is (``paper`` or ``fitted``).
        tool: What the tracked point is: ``flange`` or the ``spoon``'s bowl.
        urdf_path: The URDF the model was loaded from (the drawn arm). For an arm of
            :mod:`robot.arms` other than the LWA4: the drawn arm's own URDF (locked joints made
            fixed, meshes by absolute path), written beside the fitted geometry's cache.
        arm: Which arm: ``lwa4``, a preset of :mod:`robot.arms` or the URDF file's stem.
    """

    model: pin.Model
    collision_model: pin.GeometryModel
    visual_model: pin.GeometryModel
    collision: CollisionModel
    capsule_model: pin.GeometryModel
    tool_frame_id: int
    tool_joint: int
    tool_local: npt.NDArray[np.float64]
    reach_centre: npt.NDArray[np.float64]
    reach: float
    locked_q: npt.NDArray[np.float64]
    active_joints: tuple[int, ...]
    geometry: Geometry = "paper"
    tool: Tool = "flange"
    urdf_path: Path = URDF_PATH
    arm: str = "lwa4"

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    @property
    def segment_roles(self) -> tuple[str, ...]:
        """Report groups of the collision primitives (the links), in order."""
        return self.collision.groups


def lwa4_primitives(model: pin.Model) -> tuple[Primitive, ...]:
    """One capsule of radius ``desc.CAPSULE_RADIUS`` per link segment of ``desc.LINK_SEGMENTS``.

    In a reduced model a locked body's frame hangs off a surviving joint with a fixed
    placement: the capsule is put there, in that joint's frame.
    """
    prims = []
    for seg in desc.LINK_SEGMENTS:
        frame = model.frames[model.getFrameId(seg.body)]
        M = frame.placement
        centre = M.translation + M.rotation[:, 2] * (seg.length / 2)
        prims.append(
            Primitive(
                group=seg.role,
                joint=int(frame.parentJoint),
                centre=tuple(map(float, centre)),
                axis=tuple(map(float, M.rotation[:, 2])),
                half_length=seg.length / 2,
                radius=desc.CAPSULE_RADIUS,
            )
        )
    return tuple(prims)


def urdf_collision_names(urdf_path: Path = URDF_PATH) -> dict[str, list[str]]:
    """Names of every link's ``<collision>`` elements, in file order ``{link: [name, ...]}``."""
    root = ET.parse(urdf_path).getroot()
    return {
        link.attrib["name"]: [c.attrib.get("name", "") for c in link.findall("collision")]
        for link in root.findall("link")
    }


def link_group(link: str) -> str:
    """Report group of a link's primitives: its role in ``desc.LINK_SEGMENTS``, else its name."""
    return next((s.role for s in desc.LINK_SEGMENTS if s.body == link), link)


def _object_primitive(obj: pin.GeometryObject, group: str, name: str) -> Primitive:
    M = obj.placement
    shape = obj.geometry
    half = float(shape.halfLength) if isinstance(shape, coal.Cylinder) else 0.0
    axis = M.rotation[:, 2] if half > 0.0 else np.array([0.0, 0.0, 1.0])
    return Primitive(
        group=group,
        joint=int(obj.parentJoint),
        centre=tuple(map(float, M.translation)),
        axis=tuple(map(float, axis / np.linalg.norm(axis))),
        half_length=half,
        radius=float(shape.radius),
        name=name,
    )


def fitted_primitives(
    model: pin.Model, collision_model: pin.GeometryModel, urdf_path: Path = URDF_PATH
) -> tuple[Primitive, ...]:
    """The URDF's collision elements as Pinocchio loaded them, regrouped into primitives.

    Pinocchio names the objects ``{link}_{k}`` and keeps the file order; the k-th object of
    a link is matched with the link's k-th ``<collision>`` name. A ``..._capsule_cylinder``
    followed by its ``..._capsule_start`` and ``..._capsule_end`` spheres becomes one capsule
    (centre, axis = the cylinder placement's z axis, half-length, radius); a ``..._sphere`` a
    sphere. Each primitive is named ``{link}.{part}`` and hangs off the object's
    ``parentJoint`` with its ``placement``, as Pinocchio gives them (after reduction: the
    nearest surviving joint).

    Raises:
        InvalidParameter: the elements do not follow the naming convention, or a capsule's
            spheres are not its cylinder's ends.
    """
    names = urdf_collision_names(urdf_path)
    seen: dict[str, int] = {}
    tagged = []
    for obj in collision_model.geometryObjects:
        link = model.frames[obj.parentFrame].name
        k = seen.get(link, 0)
        seen[link] = k + 1
        if link not in names or k >= len(names[link]) or obj.name != f"{link}_{k}":
            raise InvalidParameter(f"collision object {obj.name!r} has no matching URDF element of link {link!r}")
        tagged.append((link, names[link][k], obj))
    prims: list[Primitive] = []
    i = 0
    while i < len(tagged):
        link, name, obj = tagged[i]
        if name.endswith(desc.SPHERE_SUFFIX) and isinstance(obj.geometry, coal.Sphere):
            part = name[len(link) + 1 : -len(desc.SPHERE_SUFFIX)]
            prims.append(_object_primitive(obj, link_group(link), f"{link}.{part}"))
            i += 1
            continue
        base = name[: -len(desc.CAPSULE_SUFFIXES[0])]
        trio = tagged[i : i + 3]
        ok = (
            name.endswith(desc.CAPSULE_SUFFIXES[0])
            and isinstance(obj.geometry, coal.Cylinder)
            and len(trio) == 3
            and [t[1] for t in trio] == [base + s for s in desc.CAPSULE_SUFFIXES]
            and all(t[0] == link and isinstance(t[2].geometry, coal.Sphere) for t in trio[1:])
        )
        if not ok:
            raise InvalidParameter(f"link {link!r}: collision element {name!r} is neither a capsule nor a sphere")
        prim = _object_primitive(obj, link_group(link), f"{link}.{base[len(link) + 1 :]}")
        c, a = np.array(prim.centre), np.array(prim.axis)
        for sign, (_, end_name, end) in zip((-1.0, 1.0), trio[1:], strict=True):
            off = np.linalg.norm(end.placement.translation - (c + sign * prim.half_length * a))
            if end.parentJoint != obj.parentJoint or off > END_TOLERANCE or end.geometry.radius != prim.radius:
                raise InvalidParameter(f"link {link!r}: {end_name!r} is not an end sphere of {name!r}")
        prims.append(prim)
        i += 3
    return tuple(prims)


def fitted_self_pairs(
    prims: Sequence[Primitive], names: Sequence[tuple[str, str]] = desc.FITTED_SELF_PAIRS
) -> tuple[tuple[int, int], ...]:
    """Self pairs given by primitive names (default ``desc.FITTED_SELF_PAIRS``) as indices into ``prims``."""
    index = {p.name: k for k, p in enumerate(prims)}
    missing = [n for pair in names for n in pair if n not in index]
    if missing:
        raise InvalidParameter(f"self pairs name primitives the URDF does not have: {missing}")
    return tuple((index[a], index[b]) for a, b in names)


def load(
    locked_joints: Sequence[int] = (),
    q_locked: npt.NDArray[np.float64] | None = None,
    urdf_path: Path | None = None,
    geometry: Geometry = "paper",
    tool: Tool = "flange",
) -> RobotModel:
    """Load the LWA4, optionally with some joints locked.

    Args:
        locked_joints: 1-based joint numbers to lock (section 6.1 locks 1, 3, 5, 7).
        q_locked: Full configuration ``(7,)`` [rad] the locked joints are frozen at;
            defaults to the project's q0.
        urdf_path: URDF file to load (default: :data:`URDF_PATH`, or :data:`SPOON_URDF_PATH`
            for the spoon).
        geometry: Collision geometry of the step: ``"paper"`` (one capsule of radius
            ``desc.CAPSULE_RADIUS`` per link segment, no self pairs) or ``"fitted"`` (the
            URDF's collision elements, with ``desc.FITTED_SELF_PAIRS``).
        tool: The tracked point: ``"flange"`` (``desc.TOOL_FRAME``) or ``"spoon"``
            (``desc.SPOON_FRAME``, the bowl's centre; the spoon's capsules join the geometry as
            group ``spoon``, with ``desc.SPOON_SELF_PAIRS`` in the fitted one).

    Returns:
        The loaded model bundle. For a reduced model, ``model.nq`` is the number of free joints.

    Raises:
        InvalidParameter: an unknown ``geometry`` or ``tool``.
    """
    if geometry not in GEOMETRIES:
        raise InvalidParameter(f"geometry must be one of {', '.join(GEOMETRIES)}, got {geometry!r}")
    if tool not in desc.TOOLS:
        raise InvalidParameter(f"tool must be one of {', '.join(desc.TOOLS)}, got {tool!r}")
    spoon = tool == "spoon"
    if urdf_path is None:
        urdf_path = SPOON_URDF_PATH if spoon else URDF_PATH
    q_full = desc.Q0.copy() if q_locked is None else np.asarray(q_locked, dtype=float).copy()
    if q_full.shape != (desc.NQ,):
        raise ValueError(f"q_locked must have shape ({desc.NQ},), got {q_full.shape}")
    for j in locked_joints:
        if not 1 <= j <= desc.NQ:
            raise ValueError(f"locked joint numbers are 1..{desc.NQ}, got {j}")
    mesh_dir = str(urdf_path.parent)
    model, collision_model, visual_model = pin.buildModelsFromUrdf(str(urdf_path), mesh_dir)
    if locked_joints:
        lock_ids = [model.getJointId(desc.JOINT_NAMES[j - 1]) for j in sorted(set(locked_joints))]
        model, (collision_model, visual_model) = pin.buildReducedModel(
            model, [collision_model, visual_model], lock_ids, q_full
        )
    tool_id = int(model.getFrameId(desc.SPOON_FRAME if spoon else desc.TOOL_FRAME))
    tool_frame = model.frames[tool_id]
    if geometry == "paper":
        prims, pairs = lwa4_primitives(model), ()
        if spoon:
            prims += tuple(
                p for p in fitted_primitives(model, collision_model, urdf_path) if p.group == desc.SPOON_LINK
            )
    else:
        prims = fitted_primitives(model, collision_model, urdf_path)
        pairs = fitted_self_pairs(prims, desc.FITTED_SELF_PAIRS + (desc.SPOON_SELF_PAIRS if spoon else ()))
    collision = CollisionModel.of(model, prims, self_pairs=pairs, extra_joints=(int(tool_frame.parentJoint),))
    # farthest the tracked point can be from the wrist centre: the flange offset, or the bowl's
    tool_offset = math.hypot(desc.SPOON_BOWL_X, desc.SPOON_MOUNT_Z) if spoon else desc.TOOL_OFFSET
    active = tuple(i for i in range(desc.NQ) if i + 1 not in set(locked_joints))
    return RobotModel(
        model=model,
        collision_model=collision_model,
        visual_model=visual_model,
        collision=collision,
        capsule_model=collision.geometry_model(),
        tool_frame_id=tool_id,
        tool_joint=int(tool_frame.parentJoint),
        tool_local=np.array(tool_frame.placement.translation, dtype=float),
        reach_centre=np.array([0.0, 0.0, desc.DH_D[0]]),
        reach=desc.DH_D[2] + desc.DH_D[4] + tool_offset,
        locked_q=q_full,
        active_joints=active,
        geometry=geometry,
        tool=tool,
        urdf_path=urdf_path,
    )


def planar_model(geometry: Geometry = "paper") -> RobotModel:
    """Section 6.1: joints 1, 3, 5, 7 locked at q0; joints 2, 4, 6 free."""
    return load(locked_joints=(1, 3, 5, 7), geometry=geometry)


def q0_of(robot: RobotModel) -> npt.NDArray[np.float64]:
    """The project's q0 restricted to the robot's free joints [rad]."""
    return robot.locked_q[list(robot.active_joints)].copy()


# --------------------------------------------------------------------------- any arm's URDF (robot.arms)
def _origin_after(joint: ET.Element, value: float) -> pin.SE3:
    """A joint's origin composed with its motion at ``value`` (its placement once fixed)."""
    o = joint.find("origin")
    xyz = np.array((o.attrib.get("xyz", "0 0 0") if o is not None else "0 0 0").split(), dtype=float)
    rpy = np.array((o.attrib.get("rpy", "0 0 0") if o is not None else "0 0 0").split(), dtype=float)
    a = joint.find("axis")
    axis = np.array((a.attrib.get("xyz", "1 0 0") if a is not None else "1 0 0").split(), dtype=float)
    axis /= np.linalg.norm(axis)
    if joint.attrib.get("type") == "prismatic":
        motion = pin.SE3(np.eye(3), axis * value)
    else:
        motion = pin.SE3(pin.exp3(axis * value), np.zeros(3))
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz) * motion


def drawn_urdf(
    root: ET.Element, mesh_file: Callable[[str], Path | None], locked: Mapping[str, float], out: Path
) -> Path:
    """Write the drawn arm's URDF: the locked joints fixed at their values, meshes by absolute path.

    The page draws the arm from this file, so its movable joints are exactly the model's;
    ``mesh_file`` resolves a URDF mesh filename to a file (None: left as it is). A textured
    visual mesh (COLLADA's materials) is split into one STL per coloured part, written beside
    ``out``, each its own ``<visual>`` with its material's colour: what the page draws.
    """
    root = ET.fromstring(ET.tostring(root))
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            mesh = visual.find("geometry/mesh")
            path = None if mesh is None else mesh_file(mesh.attrib.get("filename", ""))
            if mesh is None or path is None:
                continue
            mesh.attrib["filename"] = str(path)
            if path.suffix.lower() == ".dae":
                k = list(link).index(visual)
                link.remove(visual)
                for i, part in enumerate(_coloured_parts(visual, path, out.parent / f"{out.stem}-{path.stem}")):
                    link.insert(k + i, part)
    for joint in root.findall("joint"):
        name = joint.attrib.get("name", "")
        if name in locked and joint.attrib.get("type") != "fixed":
            M = _origin_after(joint, float(locked[name]))
            for tag in ("axis", "limit", "dynamics", "mimic", "origin"):
                for el in joint.findall(tag):
                    joint.remove(el)
            rpy = pin.rpy.matrixToRpy(M.rotation)
            ET.SubElement(
                joint, "origin", xyz=" ".join(map(repr, M.translation.tolist())), rpy=" ".join(map(repr, rpy.tolist()))
            )
            joint.attrib["type"] = "fixed"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".{id(root)}.tmp")
    ET.ElementTree(root).write(tmp)
    tmp.replace(out)
    return out


def _coloured_parts(visual: ET.Element, path: Path, stem: Path) -> list[ET.Element]:
    """``visual`` (a COLLADA mesh) as one ``<visual>`` per part: an STL ``{stem}-{i}.stl`` and its colour."""
    import trimesh

    scene = trimesh.load(str(path), force="scene")
    parts = []
    for i, node in enumerate(scene.graph.nodes_geometry):
        T, name = scene.graph.get(node)
        geom = scene.geometry[name].copy()
        geom.apply_transform(T)
        vis = geom.visual
        material = getattr(vis, "material", None)
        rgba = np.asarray(material.main_color if material is not None else vis.face_colors[0], dtype=float) / 255.0
        stl = stem.parent / f"{stem.name}-{i}.stl"
        stl.parent.mkdir(parents=True, exist_ok=True)
        geom.export(str(stl))
        part = ET.fromstring(ET.tostring(visual))
        part.find("geometry/mesh").attrib["filename"] = str(stl)  # type: ignore[union-attr]
        for m in part.findall("material"):
            part.remove(m)
        mat = ET.SubElement(part, "material", name=f"{stem.name}-{i}")
        ET.SubElement(mat, "color", rgba=" ".join(f"{c:.4f}" for c in rgba))
        parts.append(part)
    return parts


CYLINDER_SIDES = 24
"""Sides of the prism that stands in for a URDF ``<cylinder>`` visual (circumscribed)."""


def _shape_mesh(shape: object, scale: FloatArray) -> tuple[FloatArray, npt.NDArray[np.intp]]:
    """Vertices ``(n, 3)`` and triangles of a visual shape in its own frame [m] (a cylinder
    as its circumscribed prism, a sphere as its bounding box: both enclose the shape)."""
    if isinstance(shape, coal.BVHModelBase):
        v = np.asarray(shape.vertices(), dtype=float) * scale
        tri = np.array(
            [[t[0], t[1], t[2]] for t in (shape.tri_indices(k) for k in range(shape.num_tris))], dtype=np.intp
        )
        return v, tri.reshape(-1, 3)
    if isinstance(shape, coal.Box):
        h = np.asarray(shape.halfSide, dtype=float)
        v = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float) * h
    elif isinstance(shape, coal.Cylinder):
        a = np.linspace(0.0, 2 * np.pi, CYLINDER_SIDES, endpoint=False)
        r = float(shape.radius) / np.cos(np.pi / CYLINDER_SIDES)
        ring = np.column_stack([r * np.cos(a), r * np.sin(a)])
        h = float(shape.halfLength)
        v = np.vstack([np.column_stack([ring, np.full(len(a), z)]) for z in (-h, h)])
    elif isinstance(shape, coal.Sphere):
        r = float(shape.radius)
        v = np.array([[sx, sy, sz] for sx in (-r, r) for sy in (-r, r) for sz in (-r, r)], dtype=float)
    else:
        raise InvalidParameter(f"robot: a visual shape of kind {type(shape).__name__} cannot be fitted")
    return v, np.asarray(ConvexHull(v).simplices, dtype=np.intp)


def link_meshes(model: pin.Model, visual: pin.GeometryModel) -> dict[str, tuple[int, FloatArray, npt.NDArray[np.intp]]]:
    """Every link's visual meshes in its joint's frame: ``{link: (joint id, vertices, triangles)}``."""
    out: dict[str, tuple[int, list[FloatArray], list[npt.NDArray[np.intp]]]] = {}
    for obj in visual.geometryObjects:
        link = model.frames[obj.parentFrame].name
        v, tri = _shape_mesh(obj.geometry, np.asarray(obj.meshScale, dtype=float))
        M = obj.placement
        _, vs, ts = out.setdefault(link, (int(obj.parentJoint), [], []))
        ts.append(tri + sum(len(x) for x in vs))
        vs.append(v @ np.asarray(M.rotation).T + np.asarray(M.translation))
    return {k: (j, np.vstack(vs), np.vstack(ts)) for k, (j, vs, ts) in out.items()}
