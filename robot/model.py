"""Load the LWA4 URDF into Pinocchio (and coal capsules), full or with joints locked."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from robot import description as desc

URDF_PATH = Path(__file__).resolve().parent / "lwa4.urdf"


@dataclass(frozen=True)
class RobotModel:
    """Everything loaded from the URDF that the rest of the library needs.

    Attributes:
        model: Pinocchio kinematic/dynamic model (full or reduced).
        collision_model: The URDF's collision geometry (cylinder + two spheres per link).
        visual_model: The URDF's visual meshes.
        capsule_model: One ``coal.Capsule`` per link segment, in ``desc.LINK_SEGMENTS`` order;
            the exact union of each link's URDF collision cylinder and end spheres.
        tool_frame_id: Pinocchio frame id of the tracked tool point.
        segment_joint_ids: Pinocchio joint id carrying each segment, ``(n_links,)``.
        segment_lengths: Capsule axis length per segment [m], ``(n_links,)``.
        locked_q: Full-model configuration used for the locked joints (reduced models) [rad].
        active_joints: 0-based indices (into the full model) of the joints left free.
    """

    model: pin.Model
    collision_model: pin.GeometryModel
    visual_model: pin.GeometryModel
    capsule_model: pin.GeometryModel
    tool_frame_id: int
    segment_joint_ids: npt.NDArray[np.int64]
    segment_lengths: npt.NDArray[np.float64]
    locked_q: npt.NDArray[np.float64]
    active_joints: tuple[int, ...]

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    @property
    def segment_roles(self) -> tuple[str, ...]:
        return tuple(s.role for s in desc.LINK_SEGMENTS)


def _capsule_model(model: pin.Model) -> tuple[pin.GeometryModel, list[int]]:
    geom = pin.GeometryModel()
    joint_ids = []
    for seg in desc.LINK_SEGMENTS:
        frame_id = model.getFrameId(seg.body)
        frame = model.frames[frame_id]
        # In a reduced model a locked body's frame hangs off a surviving joint with a
        # fixed placement: put the capsule there, in that joint's frame.
        placement = frame.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, seg.length / 2]))
        obj = pin.GeometryObject(
            f"{seg.role}_capsule",
            frame.parentJoint,
            frame_id,
            placement,
            coal.Capsule(desc.CAPSULE_RADIUS, seg.length),
        )
        geom.addGeometryObject(obj)
        joint_ids.append(int(frame.parentJoint))
    return geom, joint_ids


def load(
    locked_joints: Sequence[int] = (),
    q_locked: npt.NDArray[np.float64] | None = None,
    urdf_path: Path = URDF_PATH,
) -> RobotModel:
    """Load the LWA4, optionally with some joints locked.

    Args:
        locked_joints: 1-based joint numbers to lock (section 6.1 locks 1, 3, 5, 7).
        q_locked: Full configuration ``(7,)`` [rad] the locked joints are frozen at;
            defaults to the project's q0.
        urdf_path: URDF file to load.

    Returns:
        The loaded model bundle. For a reduced model, ``model.nq`` is the number of free joints.
    """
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
    capsules, joint_ids = _capsule_model(model)
    active = tuple(i for i in range(desc.NQ) if i + 1 not in set(locked_joints))
    return RobotModel(
        model=model,
        collision_model=collision_model,
        visual_model=visual_model,
        capsule_model=capsules,
        tool_frame_id=int(model.getFrameId(desc.TOOL_FRAME)),
        segment_joint_ids=np.array(joint_ids, dtype=np.int64),
        segment_lengths=np.array([s.length for s in desc.LINK_SEGMENTS]),
        locked_q=q_full,
        active_joints=active,
    )


def planar_model() -> RobotModel:
    """Section 6.1: joints 1, 3, 5, 7 locked at q0; joints 2, 4, 6 free."""
    return load(locked_joints=(1, 3, 5, 7))


def q0_of(robot: RobotModel) -> npt.NDArray[np.float64]:
    """The project's q0 restricted to the robot's free joints [rad]."""
    return robot.locked_q[list(robot.active_joints)].copy()
