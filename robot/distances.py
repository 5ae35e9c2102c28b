"""Link-obstacle distances, closest points, escape directions and closest-point Jacobians.

Two paths compute the same quantities:

* :func:`capsule_sphere` -- the fast path for the common case (capsule links, sphere
  obstacles), vectorised over all pairs with numpy; no per-pair Python loop.
* :class:`CoalDistances` -- the general path through Pinocchio's ``GeometryModel`` and
  ``pin.computeDistances`` (coal), for any shape; the tests hold the fast path equal to it.

Conventions: ``d`` is the surface distance [m] (negative when the sphere penetrates the
capsule), ``p_link`` the closest point on the link's surface (on the capsule's axis side when
penetrating), ``u`` the unit vector from the obstacle to the link: moving the link along ``u``
increases ``d``. Pairs are ordered link-major: pair ``k * n_obs + j`` is link k, obstacle j.
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from robot.model import RobotModel

FloatArray = npt.NDArray[np.float64]

COINCIDENT_EPS = 1e-12
"""Axis-to-centre distance [m] below which the escape direction is undefined and a fixed
perpendicular to the link axis is used instead."""


@dataclass
class PairDistances:
    """Distances of every link to every obstacle at one configuration.

    Attributes:
        d: Surface distances ``(n_links, n_obs)`` [m].
        p_link: Closest points on the links, world frame ``(n_links, n_obs, 3)`` [m].
        u: Unit escape directions (obstacle -> link) ``(n_links, n_obs, 3)``.
    """

    d: FloatArray
    p_link: FloatArray
    u: FloatArray

    @property
    def collision(self) -> npt.NDArray[np.bool_]:
        """``(n_links, n_obs)``: touching or penetrating (d <= 0)."""
        return self.d <= 0.0


def segment_endpoints(
    data: pin.Data, robot: RobotModel, out_a: FloatArray | None = None, out_b: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """World endpoints of every link segment after forward kinematics.

    Returns:
        ``(a, b)``, each ``(n_links, 3)`` [m]: segment start (the joint origin) and end.
    """
    n = len(robot.segment_joint_ids)
    a = np.empty((n, 3)) if out_a is None else out_a
    b = np.empty((n, 3)) if out_b is None else out_b
    for k, obj in enumerate(robot.capsule_model.geometryObjects):
        M = data.oMi[obj.parentJoint] * obj.placement
        half = robot.segment_lengths[k] / 2
        axis = M.rotation[:, 2]
        a[k] = M.translation - half * axis
        b[k] = M.translation + half * axis
    return a, b


def capsule_sphere(
    a: FloatArray, b: FloatArray, link_radius: float, centres: FloatArray, radii: FloatArray
) -> PairDistances:
    """Capsule links against sphere obstacles, all pairs at once.

    Args:
        a: Segment starts ``(n_links, 3)`` [m].
        b: Segment ends ``(n_links, 3)`` [m].
        link_radius: Capsule radius [m].
        centres: Obstacle centres ``(n_obs, 3)`` [m].
        radii: Obstacle radii ``(n_obs,)`` [m] (0 for the paper's point obstacles).

    Returns:
        Distances, closest points on the link surfaces and escape directions.
    """
    ab = b - a  # (L, 3)
    ab2 = np.einsum("ij,ij->i", ab, ab)  # (L,)
    ap = centres[None, :, :] - a[:, None, :]  # (L, O, 3)
    t = np.clip(np.einsum("loi,li->lo", ap, ab) / ab2[:, None], 0.0, 1.0)
    c_axis = a[:, None, :] + t[..., None] * ab[:, None, :]  # closest point on the axis
    diff = c_axis - centres[None, :, :]
    r = np.sqrt(np.einsum("loi,loi->lo", diff, diff))
    u = np.empty_like(diff)
    ok = r > COINCIDENT_EPS
    u[ok] = diff[ok] / r[ok][:, None]
    if not ok.all():
        # Obstacle centre on the link axis: any direction perpendicular to the axis escapes;
        # take the one closest to world x (or y when the axis is along x). Finite, repeatable.
        for li, oi in zip(*np.nonzero(~ok), strict=True):
            axis = ab[li] / np.sqrt(ab2[li])
            ref = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            perp = ref - axis * (ref @ axis)
            u[li, oi] = perp / np.linalg.norm(perp)
    d = r - link_radius - radii[None, :]
    p_link = c_axis - link_radius * u
    return PairDistances(d=d, p_link=p_link, u=u)


def closest_point_jacobians(data: pin.Data, robot: RobotModel, p_link: FloatArray) -> FloatArray:
    """Translational Jacobians of the closest points, all pairs at once.

    A closest point ``p`` fixed on link k moves with ``J_c[:, j] = v_j + w_j x p`` for the
    joints j that carry link k (``data.J`` holds the world-frame joint twists after
    ``pin.computeJointJacobians``), zero for the others.

    Args:
        data: Pinocchio data after ``computeJointJacobians`` (or its time variation).
        robot: The loaded model.
        p_link: Closest points ``(n_links, n_obs, 3)`` [m].

    Returns:
        ``(n_links, n_obs, 3, nv)``.
    """
    J = data.J  # (6, nv), world frame
    Jv, Jw = J[:3], J[3:]
    nv = J.shape[1]
    # w_j x p = -[p]x w_j: (L, O, 3, nv)
    cross = np.cross(Jw.T[None, None, :, :], p_link[:, :, None, :]).transpose(0, 1, 3, 2)
    Jc = Jv[None, None] + cross
    mask = np.arange(nv)[None, :] < robot.segment_joint_ids[:, None]  # (L, nv): joint carries link
    return Jc * mask[:, None, None, :]


def subtask_vector(data: pin.Data, robot: RobotModel, pairs: PairDistances, speed: FloatArray) -> FloatArray:
    """``g = sum_ij J_cij^T (s_ij u_ij)``, Eq. (17), without forming the J_cij.

    With ``w = s u`` and the world twists ``(v_j, w_j)`` of ``data.J``,
    ``J_c[:, j]^T w = v_j . w + w_j . (p x w)``: summing ``w`` and ``p x w`` per link and then
    over the links each joint carries gives ``g`` in a few small products.

    Args:
        data: Pinocchio data after ``computeJointJacobians``.
        robot: The loaded model.
        pairs: Distances at the same configuration.
        speed: Escape speeds ``(n_links, n_obs)`` [m/s].

    Returns:
        ``g`` ``(nv,)`` [rad/s].
    """
    w = speed[..., None] * pairs.u  # (L, O, 3)
    force = w.sum(axis=1)  # (L, 3)
    torque = np.cross(pairs.p_link, w).sum(axis=1)  # (L, 3)
    J = data.J
    per_link = J[:3].T @ force.T + J[3:].T @ torque.T  # (nv, L)
    nv = J.shape[1]
    mask = np.arange(nv)[:, None] < robot.segment_joint_ids[None, :]
    return (per_link * mask).sum(axis=1)


class CoalDistances:
    """The general path: coal through Pinocchio's GeometryModel, for any link shape.

    Builds a geometry model with the robot's capsules and one sphere per obstacle, and one
    collision pair per link-obstacle pair; :meth:`compute` calls ``pin.computeDistances``
    once for all of them.
    """

    def __init__(self, robot: RobotModel, centres: FloatArray, radii: FloatArray) -> None:
        self.robot = robot
        self.geom_model = robot.capsule_model.copy()
        self.n_links = len(robot.capsule_model.geometryObjects)
        self.n_obs = len(radii)
        self._obs_ids = []
        for j, (c, r) in enumerate(zip(centres, radii, strict=True)):
            shape = coal.Sphere(max(float(r), 1e-12))
            obj = pin.GeometryObject(f"obstacle_{j + 1}", 0, 0, pin.SE3(np.eye(3), np.asarray(c, float)), shape)
            self._obs_ids.append(self.geom_model.addGeometryObject(obj))
        for k in range(self.n_links):
            for gid in self._obs_ids:
                self.geom_model.addCollisionPair(pin.CollisionPair(k, gid))
        self.geom_data = self.geom_model.createData()
        self._radii = np.asarray(radii, dtype=float)

    def compute(self, model: pin.Model, data: pin.Data, q: FloatArray) -> PairDistances:
        """Distances at ``q`` (runs forward kinematics)."""
        pin.computeDistances(model, data, self.geom_model, self.geom_data, q)
        n_l, n_o = self.n_links, self.n_obs
        d = np.empty((n_l, n_o))
        p_link = np.empty((n_l, n_o, 3))
        u = np.empty((n_l, n_o, 3))
        for idx, res in enumerate(self.geom_data.distanceResults):
            k, j = divmod(idx, n_o)
            # A sphere of radius 0 is modelled with 1e-12 m: add it back.
            d[k, j] = res.min_distance + (1e-12 if self._radii[j] <= 0.0 else 0.0)
            p1 = res.getNearestPoint1()
            p_link[k, j] = p1
            n = p1 - self.geom_data.oMg[self._obs_ids[j]].translation
            norm = np.linalg.norm(n)
            u[k, j] = n / norm if norm > COINCIDENT_EPS else -np.asarray(res.normal)
        return PairDistances(d=d, p_link=p_link, u=u)
