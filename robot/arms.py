"""Any serial arm from a URDF: the LWA4, the Panda and the xArm7 of example-robot-data, or a file.

:func:`load_arm` returns the same :class:`robot.model.RobotModel` that :func:`robot.model.load`
returns for the LWA4, so :class:`robot.sim.Simulation` runs any of them unchanged:

* **Joints.** The chain is the joints from the base to the chain end (a link or frame; by
  default the tracked point's). Every other joint (a gripper's fingers) is locked at its q0
  value with ``pin.buildReducedModel``. The kept joints must be revolute with finite position,
  speed and effort limits, which come from the URDF; continuous joints (no limits, two
  configuration numbers) are refused.
* **Tracked point.** A frame of the URDF and an offset in that frame [m].
* **Collision geometry** fitted to the visual meshes (:func:`robot.fit.fit_mesh`): per link,
  one capsule, cut into up to ``robot.fit.MAX_PRIMITIVES`` capsules or spheres where that saves
  enough volume (``geometry="fitted"``), or exactly one capsule per link with no self pairs
  (``geometry="paper"``, the paper's reading of one capsule per link). Self pairs of the fitted
  geometry: every two primitives on joints at least ``SELF_GAP`` joints apart that are at least
  ``SELF_CLEARANCE`` apart at q0 (pairs that touch at q0 are links the arm's own shape keeps
  together). The fit takes seconds, so it is cached (``robot.kernels.cache_dir() / "arms"``),
  keyed by the URDF, its meshes and the fit's settings.
* **The reach ball** the step's divergence check uses: centred on the first joint, radius the
  sum of the distances between consecutive joint origins and to the tracked point (an upper
  bound in every configuration).

Panda and xArm7 need the optional extra ``robots`` (``pip install lwa4-avoid[robots]``:
``example-robot-data``, and ``pycollada`` for the Panda's COLLADA meshes in the page).
"""

from __future__ import annotations

import hashlib
import json
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from robot import fit
from robot import kernels as K
from robot import model as lwa4_model
from robot.collision import CollisionModel, Primitive
from robot.errors import InvalidParameter
from robot.model import Geometry, RobotModel

FloatArray = npt.NDArray[np.float64]

MIN_JOINTS = 4
"""Fewest free joints the project can use: the 3-row position task and one joint of
self-motion for the sub-task (Eq. 12)."""
SELF_GAP = 2
"""Least number of joints between two primitives for them to form a self pair."""
SELF_CLEARANCE = 0.01
"""Least distance at q0 for a candidate self pair to be kept [m]."""
FIT_VERSION = 2
"""Bumped whenever the fit's rule changes (part of the cache key)."""
REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")


@dataclass(frozen=True)
class ArmSpec:
    """How to load one arm from its URDF.

    Attributes:
        name: Name used in results and on the command line.
        urdf: The URDF file.
        package_dirs: Folders ``package://`` mesh paths are resolved in.
        tool_frame: URDF frame (link) the tracked point is fixed to.
        tool_offset: Tracked point in that frame ``(3,)`` [m].
        q0: Start angles by joint name [rad]; joints not named start at 0 (or the middle of
            their range when 0 is outside it).
        chain_end: Link or frame that ends the chain (default ``tool_frame``).
        locked: Joints locked at these values even when on the chain [rad or m].
    """

    name: str
    urdf: Path
    package_dirs: tuple[Path, ...] = ()
    tool_frame: str | None = None
    tool_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q0: Mapping[str, float] = field(default_factory=dict)
    chain_end: str | None = None
    locked: Mapping[str, float] = field(default_factory=dict)


def _example_robot_data() -> Path:
    """The ``share`` folder of example-robot-data (``package://example-robot-data/...``)."""
    from importlib.metadata import PackageNotFoundError, distribution

    try:
        share = Path(str(distribution("example-robot-data").locate_file("cmeel.prefix/share")))
    except PackageNotFoundError:
        raise InvalidParameter(
            "robot: panda and xarm7 need example-robot-data: pip install 'lwa4-avoid[robots]'"
        ) from None
    if not (share / "example-robot-data" / "robots").is_dir():
        raise InvalidParameter(f"robot: example-robot-data's robots are not under {share}")
    return share


def preset(name: str) -> ArmSpec:
    """The arms the project knows by name besides the LWA4 (``panda``, ``xarm7``).

    Start poses (ours): the Panda's ``default`` state of its SRDF (elbow bent, hand down); the
    xArm7's SRDF ``home`` is the straight, singular arm, so ours bends it like the Panda's
    (shoulder forward 0.3 rad, elbow 1.2 rad, wrist 0.9 rad: the hand points down and forward).

    Raises:
        InvalidParameter: an unknown name, or example-robot-data not installed.
    """
    if name not in PRESETS:
        raise InvalidParameter(f"robot must be one of lwa4, {', '.join(PRESETS)} or a PATH.urdf, got {name!r}")
    share = _example_robot_data()
    robots = share / "example-robot-data" / "robots"
    if name == "panda":
        return ArmSpec(
            name="panda",
            urdf=robots / "panda_description" / "urdf" / "panda.urdf",
            package_dirs=(share,),
            tool_frame="panda_hand_tcp",
            q0={"panda_joint2": -0.785398, "panda_joint4": -2.35619, "panda_joint6": 1.5707, "panda_joint7": 0.785398},
            locked={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02},
        )
    return ArmSpec(
        name="xarm7",
        urdf=robots / "xarm_description" / "urdf" / "xarm7.urdf",
        package_dirs=(share,),
        tool_frame="link_eef",
        q0={"joint2": 0.3, "joint4": 1.2, "joint6": 0.9},
    )


PRESETS = ("panda", "xarm7")
"""Arms loaded from example-robot-data by name."""
ROBOTS = ("lwa4", *PRESETS)
"""Every arm known by name; any ``PATH.urdf`` works too."""


def load_arm(
    robot: str | Path = "lwa4",
    geometry: Geometry = "fitted",
    *,
    tool_frame: str | None = None,
    tool_offset: Sequence[float] | None = None,
    q0: Mapping[str, float] | None = None,
    chain_end: str | None = None,
) -> RobotModel:
    """Load an arm by name (``lwa4``, ``panda``, ``xarm7``) or from a ``PATH.urdf``.

    Args:
        robot: The arm's name or URDF file.
        geometry: ``fitted`` (several primitives per link where needed, self pairs) or
            ``paper`` (one capsule per link; for the LWA4 the paper's capsules).
        tool_frame: URDF frame of the tracked point (default: the preset's, or for a file
            the last link of the chain).
        tool_offset: Tracked point in ``tool_frame`` ``(3,)`` [m] (default the preset's or 0).
        q0: Start angles by joint name [rad] (default the preset's; others 0).
        chain_end: Link or frame ending the chain (default the tracked point's frame).

    Raises:
        InvalidParameter: the arm cannot be used, and why (see :func:`load_spec`).
    """
    if str(robot) == "lwa4":
        if tool_frame is not None or tool_offset is not None or q0 is not None or chain_end is not None:
            raise InvalidParameter("robot: the LWA4's tool, q0 and chain are the paper's; use robot.model.load")
        return lwa4_model.load(geometry=geometry)
    if str(robot) in PRESETS:
        spec = preset(str(robot))
    elif str(robot).endswith(".urdf"):
        path = Path(robot).expanduser()
        spec = ArmSpec(name=path.stem, urdf=path, package_dirs=(path.parent,))
    else:
        raise InvalidParameter(f"robot must be one of {', '.join(ROBOTS)} or a PATH.urdf, got {str(robot)!r}")
    changes: dict[str, object] = {}
    if tool_frame is not None:
        changes["tool_frame"] = tool_frame
    if tool_offset is not None:
        off = np.asarray(tool_offset, dtype=float).reshape(-1)
        if off.shape != (3,) or not np.isfinite(off).all():
            raise InvalidParameter(f"tool_offset must be 3 finite numbers [m], got {tool_offset!r}")
        changes["tool_offset"] = tuple(map(float, off))
    if q0 is not None:
        changes["q0"] = dict(q0)
    if chain_end is not None:
        changes["chain_end"] = chain_end
    from dataclasses import replace

    return load_spec(replace(spec, **changes), geometry)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- URDF checks
def _mesh_file(filename: str, urdf: Path, package_dirs: Sequence[Path]) -> Path | None:
    """Where a URDF mesh filename points to, or None when no such file exists."""
    if filename.startswith("package://"):
        rel = filename[len("package://") :]
        candidates = [Path(d) / rel for d in package_dirs]
        candidates += [Path(d) / rel.split("/", 1)[-1] for d in package_dirs]
    elif filename.startswith("file://"):
        candidates = [Path(filename[len("file://") :])]
    else:
        candidates = [urdf.parent / filename]
    return next((c.resolve() for c in candidates if c.is_file()), None)


def _read_urdf(spec: ArmSpec) -> ET.Element:
    """Parse the URDF and check every visual mesh exists.

    Raises:
        InvalidParameter: no file, not XML, not a URDF, or a visual mesh missing.
    """
    if not spec.urdf.is_file():
        raise InvalidParameter(f"robot: no URDF file at {spec.urdf}")
    try:
        root = ET.parse(spec.urdf).getroot()
    except ET.ParseError as exc:
        raise InvalidParameter(f"robot: {spec.urdf} is not valid XML: {exc}") from None
    if root.tag != "robot":
        raise InvalidParameter(f"robot: {spec.urdf} is not a URDF (its root is <{root.tag}>, expected <robot>)")
    for link in root.findall("link"):
        for mesh in link.findall("visual/geometry/mesh"):
            name = mesh.attrib.get("filename", "")
            if _mesh_file(name, spec.urdf, spec.package_dirs) is None:
                raise InvalidParameter(
                    f"robot: meshes missing: link {link.attrib.get('name')!r} draws {name!r}, which is not a file "
                    f"(looked beside the URDF and in {', '.join(map(str, spec.package_dirs)) or 'no package folder'})"
                )
    return root


def _start_value(model: pin.Model, j: int, q0: Mapping[str, float]) -> float:
    name = model.names[j]
    lo, hi = float(model.lowerPositionLimit[model.idx_qs[j]]), float(model.upperPositionLimit[model.idx_qs[j]])
    if name in q0:
        return float(q0[name])
    return 0.0 if lo <= 0.0 <= hi else 0.5 * (lo + hi)


def _chain(model: pin.Model, spec: ArmSpec) -> tuple[str, int, list[int]]:
    """The tracked frame's name, the chain's last joint and the chain's joints (base first).

    Raises:
        InvalidParameter: a frame that is not in the URDF, or a branching tree and no chain end.
    """
    for label, name in (("tool_frame", spec.tool_frame), ("chain_end", spec.chain_end)):
        if name is not None and not model.existFrame(name):
            raise InvalidParameter(f"{label}: the URDF has no link or frame {name!r}")
    end = spec.chain_end or spec.tool_frame
    if end is None:
        children = {j: [k for k in range(1, model.njoints) if model.parents[k] == j] for j in range(model.njoints)}
        branch = next((j for j, c in children.items() if len(c) > 1), None)
        if branch is not None:
            names = ", ".join(model.names[k] for k in children[branch])
            raise InvalidParameter(
                f"robot: not a serial chain: after joint {model.names[branch]!r} the tree branches into {names}; "
                "name the chain's end (chain_end, a link) to lock the other branches"
            )
        last = model.njoints - 1
        tool = next(f.name for f in reversed(model.frames) if f.parentJoint == last and f.type == pin.BODY)
    else:
        last = int(model.frames[model.getFrameId(end)].parentJoint)
        tool = spec.tool_frame or end
    chain, j = [], last
    while j > 0:
        chain.append(j)
        j = int(model.parents[j])
    return tool, last, chain[::-1]


def _kind(shortname: str) -> str:
    """``revolute``, ``prismatic`` or Pinocchio's name of a joint model."""
    if shortname in REVOLUTE:
        return "revolute"
    return "prismatic" if shortname.startswith(("JointModelP", "JointModelPrismatic")) else shortname


def _check_joints(model: pin.Model, chain: Sequence[int], spec: ArmSpec) -> None:
    """Every joint of the URDF takes one number; the chain's are revolute with real limits."""
    for j in range(1, model.njoints):
        if model.nqs[j] != 1 or model.nvs[j] != 1:
            raise InvalidParameter(
                f"robot: joint {model.names[j]!r} is continuous or multi-axis ({model.nqs[j]} configuration numbers); "
                "the project needs revolute joints with position limits"
            )
    free = [j for j in chain if model.names[j] not in spec.locked]
    kinds = {_kind(model.joints[j].shortname()) for j in free}
    if "revolute" not in kinds:
        raise InvalidParameter(f"robot: no revolute joints on the chain (found {', '.join(sorted(kinds)) or 'none'})")
    for j in free:
        name, kind, i = model.names[j], _kind(model.joints[j].shortname()), model.idx_vs[j]
        if kind != "revolute":
            raise InvalidParameter(f"robot: joint {name!r} is {kind}; only revolute joints can be on the chain")
        lo, hi = model.lowerPositionLimit[i], model.upperPositionLimit[i]
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi and hi - lo < 1e3):
            raise InvalidParameter(f"robot: joint {name!r} has no position limits in the URDF (got [{lo}, {hi}] rad)")
        if not (model.velocityLimit[i] > 0.0 and model.effortLimit[i] > 0.0):
            raise InvalidParameter(f"robot: joint {name!r} needs a velocity and an effort limit > 0 in the URDF")
    if len(free) < MIN_JOINTS:
        raise InvalidParameter(
            f"robot: the chain has {len(free)} free joints, fewer than the {MIN_JOINTS} the task needs "
            "(3 for the tip's position, at least 1 of self-motion for the obstacle sub-task)"
        )


# --------------------------------------------------------------------------- meshes and fit
def _cache_key(spec: ArmSpec, geometry: Geometry, root: ET.Element) -> str:
    h = hashlib.sha256(
        f"{FIT_VERSION} {geometry} {fit.SPLIT_FRACTIONS} {fit.SPLIT_GAIN} {fit.MAX_PRIMITIVES} {fit.QUICK_STEPS}".encode()
    )
    h.update(spec.urdf.read_bytes())
    for mesh in root.findall("link/visual/geometry/mesh"):
        path = _mesh_file(mesh.attrib.get("filename", ""), spec.urdf, spec.package_dirs)
        assert path is not None  # _read_urdf checked them
        h.update(path.read_bytes())
    h.update(json.dumps({**dict(spec.q0), **dict(spec.locked)}, sort_keys=True).encode())
    return h.hexdigest()[:24]


def _fitted(
    model: pin.Model, visual: pin.GeometryModel, geometry: Geometry, cache: Path
) -> list[tuple[int, fit.FittedPrimitive]]:
    """``(joint, primitive)`` of every link with meshes, read from ``cache`` when it is there."""
    try:
        rows = json.loads(cache.read_text())
        return [
            (int(r["joint"]), fit.FittedPrimitive(r["link"], r["part"], tuple(r["centre"]), tuple(r["axis"]),
                                                  float(r["half_length"]), float(r["radius"])))
            for r in rows
        ]  # fmt: skip
    except (OSError, ValueError, KeyError, TypeError):  # no cache yet, or an unreadable one: fit again
        pass
    out = []
    for link, (joint, v, tri) in lwa4_model.link_meshes(model, visual).items():
        for p in fit.fit_mesh(link, v, tri, fit.MAX_PRIMITIVES if geometry == "fitted" else 1):
            out.append((joint, p))
    cache.parent.mkdir(parents=True, exist_ok=True)
    rows = [
        {
            "joint": j,
            **{k: getattr(p, k) for k in ("link", "part", "half_length", "radius")},
            "centre": list(p.centre),
            "axis": list(p.axis),
        }
        for j, p in out
    ]
    tmp = cache.with_suffix(f".{id(out)}.tmp")
    tmp.write_text(json.dumps(rows, indent=1))
    tmp.replace(cache)
    return out


def _self_pairs(model: pin.Model, prims: Sequence[Primitive], q: FloatArray) -> tuple[tuple[int, int], ...]:
    """Pairs on joints ``SELF_GAP`` or more apart, at least ``SELF_CLEARANCE`` apart at ``q``."""
    depth = {0: 0}
    for j in range(1, model.njoints):
        depth[j] = depth[int(model.parents[j])] + 1
    geom = CollisionModel.of(model, tuple(prims)).geometry_model()
    data, gdata = model.createData(), pin.GeometryData(geom)
    pin.updateGeometryPlacements(model, data, geom, gdata, q)
    pairs = []
    for a in range(len(prims)):
        for b in range(a):
            if abs(depth[prims[a].joint] - depth[prims[b].joint]) < SELF_GAP:
                continue
            Ma, Mb = gdata.oMg[a], gdata.oMg[b]
            res = coal.distance(
                geom.geometryObjects[a].geometry,
                coal.Transform3s(Ma.rotation, Ma.translation),
                geom.geometryObjects[b].geometry,
                coal.Transform3s(Mb.rotation, Mb.translation),
                coal.DistanceRequest(),
                coal.DistanceResult(),
            )
            if res >= SELF_CLEARANCE:
                pairs.append((a, b))
    return tuple(pairs)


# --------------------------------------------------------------------------- loading
def load_spec(spec: ArmSpec, geometry: Geometry = "fitted") -> RobotModel:
    """Load the arm ``spec`` describes (see the module docstring for the readings).

    Raises:
        InvalidParameter: no URDF, not a URDF, meshes missing, a frame not in it, a
            branching tree without a chain end, continuous or prismatic joints on the chain,
            no revolute joint, missing limits, fewer than ``MIN_JOINTS`` free joints, no
            visual meshes on the moving links, or an unknown ``geometry``.
    """
    if geometry not in lwa4_model.GEOMETRIES:
        raise InvalidParameter(f"geometry must be one of {', '.join(lwa4_model.GEOMETRIES)}, got {geometry!r}")
    root = _read_urdf(spec)
    full = pin.buildModelFromUrdf(str(spec.urdf))
    unknown = [n for n in (*spec.q0, *spec.locked) if not full.existJointName(n)]
    if unknown:
        raise InvalidParameter(f"q0: the URDF has no joint named {unknown[0]!r}")
    tool, _, chain = _chain(full, spec)
    _check_joints(full, chain, spec)
    q_full = np.array([_start_value(full, j, {**spec.q0, **spec.locked}) for j in range(1, full.njoints)])
    free = [j for j in chain if full.names[j] not in spec.locked]
    lock_ids = [j for j in range(1, full.njoints) if j not in free]
    dirs = [str(d) for d in spec.package_dirs] or [str(spec.urdf.parent)]
    visual = pin.buildGeomFromUrdf(full, str(spec.urdf), pin.GeometryType.VISUAL, package_dirs=dirs)
    model = full
    if lock_ids:
        model, (visual,) = pin.buildReducedModel(full, [visual], lock_ids, q_full)
    q0 = q_full[[j - 1 for j in free]]
    moving = [o for o in visual.geometryObjects if o.parentJoint > 0]
    if not moving:
        raise InvalidParameter(
            f"robot: meshes missing: no link moved by the chain's joints has a visual in {spec.urdf}"
        )
    cache = K.cache_dir() / "arms" / f"{spec.name}-{_cache_key(spec, geometry, root)}"
    fitted = _fitted(model, visual, geometry, cache.with_suffix(".json"))
    prims = tuple(
        Primitive(
            group=p.link, joint=j, centre=p.centre, axis=p.axis, half_length=p.half_length, radius=p.radius, name=p.name
        )
        for j, p in fitted
    )
    pairs = _self_pairs(model, prims, q0) if geometry == "fitted" else ()
    frame = model.frames[model.getFrameId(tool)]
    offset = pin.SE3(np.eye(3), np.asarray(spec.tool_offset, dtype=float))
    tool_id = int(
        model.addFrame(
            pin.Frame(
                "tracked_point",
                frame.parentJoint,
                model.getFrameId(tool),
                frame.placement * offset,
                pin.FrameType.OP_FRAME,
            )
        )
    )
    tool_frame = model.frames[tool_id]
    collision = CollisionModel.of(model, prims, self_pairs=pairs, extra_joints=(int(tool_frame.parentJoint),))
    data = model.createData()
    pin.forwardKinematics(model, data, q0)
    steps = [float(np.linalg.norm(model.jointPlacements[j].translation)) for j in range(2, model.njoints)]
    locked = {full.names[j]: float(q_full[j - 1]) for j in lock_ids}
    capsules = collision.geometry_model()
    drawn = cache.with_suffix(".urdf")  # written once per cache key, like the fit

    def mesh_file(name: str) -> Path | None:
        return _mesh_file(name, spec.urdf, spec.package_dirs)

    return RobotModel(
        model=model,
        collision_model=capsules,
        visual_model=visual,
        collision=collision,
        capsule_model=capsules,
        tool_frame_id=tool_id,
        tool_joint=int(tool_frame.parentJoint),
        tool_local=np.array(tool_frame.placement.translation, dtype=float),
        reach_centre=np.array(data.oMi[1].translation, dtype=float),
        reach=sum(steps) + float(np.linalg.norm(tool_frame.placement.translation)),
        locked_q=q_full,
        active_joints=tuple(j - 1 for j in free),
        geometry=geometry,
        tool="flange",
        urdf_path=drawn if drawn.is_file() else lwa4_model.drawn_urdf(root, mesh_file, locked, drawn),
        arm=spec.name,
    )


def report(name: str) -> str:
    """The fitted primitives of an arm and how far its visual vertices lie outside them, as Markdown
    (``python -m robot.arms NAME``; the vertices as Pinocchio loads them, in each link's joint
    frame of the reduced model)."""
    rob = load_arm(name)
    meshes = lwa4_model.link_meshes(rob.model, rob.visual_model)
    lines = [f"{name}: {rob.nv} joints, {len(rob.collision)} primitives, {len(rob.collision.self_pairs)} self pairs, "
             f"reach {rob.reach:.3f} m from {tuple(round(float(x), 3) for x in rob.reach_centre)}", "",
             "| link | primitives | radii [mm] | half-lengths [mm] | vertices | max vertex excess [mm] |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for link in rob.collision.groups:
        prims = [p for p in rob.collision.primitives if p.group == link]
        fitted = [fit.FittedPrimitive(link, p.name, p.centre, p.axis, p.half_length, p.radius) for p in prims]
        v = meshes[link][1]
        worst = 1000 * float(fit.excess(v, fitted).max())
        lines.append(f"| {link} | {len(prims)} | {', '.join(f'{1000 * p.radius:.1f}' for p in prims)} | "
                     f"{', '.join(f'{1000 * p.half_length:.1f}' for p in prims)} | {len(v)} | {worst:.4f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys

    for arg in sys.argv[1:] or list(PRESETS):
        print(report(arg))
