"""Sub-task objective functions: the escape velocity of Eq. (18) and the classic baselines.

Every method here produces the sub-task joint velocity of Eq. (16)/(17) in the same form,

    g = sum_i sum_j J_ci^T (s(d_ij) u_ij),

where ``d_ij`` is the surface distance of link i to obstacle j [m], ``u_ij`` the unit vector
from obstacle j to the closest point on link i (moving along it increases ``d_ij``) and
``J_ci`` the translational Jacobian of that closest point. Only the scalar *escape speed*
``s(d)`` differs, so a method is a small frozen dataclass with ``escape_speed``; the controller
never changes when one is added. For the gradient methods, ``grad_q d_ij = J_ci^T u_ij``, so
``s(d) = k df/dd`` with the sign that increases clearance.

Distances below zero (penetration) are clamped where a method would otherwise grow without
bound; the clamp is a documented parameter.

Each class declares its own code and parameters for the compiled step (``kernel_code``,
:meth:`kernel_prm`); the formula itself is written once, in :func:`robot.kernels.escape_speed`,
and :meth:`escape_speed` here evaluates that same function. Defaults and ranges come from the
parameter table, :mod:`robot.params`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from robot import kernels as K
from robot.errors import InvalidParameter
from robot.params import default, param

FloatArray = npt.NDArray[np.float64]


@runtime_checkable
class Objective(Protocol):
    """A sub-task objective: escape speed per link-obstacle pair."""

    name: ClassVar[str]
    kernel_code: ClassVar[int]

    def kernel_prm(self) -> tuple[float, float, float]:
        """The three parameters :func:`robot.kernels.escape_speed` reads for this objective."""
        ...

    def escape_speed(self, d: FloatArray) -> FloatArray:
        """Scalar speed ``s(d)`` along ``u`` for each pair.

        Args:
            d: Surface distances ``(n_pairs,)`` [m].

        Returns:
            ``(n_pairs,)`` [m/s] for the escape velocity, [m/s per unit gain] for the others.
        """
        ...


class _Compiled:
    """``escape_speed`` through the compiled formula of :func:`robot.kernels.escape_speed`."""

    kernel_code: ClassVar[int]

    def kernel_prm(self) -> tuple[float, float, float]:  # pragma: no cover - each class defines it
        raise NotImplementedError

    def escape_speed(self, d: FloatArray) -> FloatArray:
        """Escape speed of each distance in ``d`` (any shape) [m/s per unit gain]."""
        arr = np.asarray(d, dtype=np.float64)
        flat = np.ascontiguousarray(arr).reshape(-1)
        out = np.empty_like(flat)
        a, b, c = self.kernel_prm()
        K.escape_speeds(self.kernel_code, a, b, c, flat, out)
        return out.reshape(arr.shape)


@dataclass(frozen=True)
class EscapeVelocity(_Compiled):
    """The paper's new method, Eq. (17)-(18): ``v_cij = v_m exp(-d_ij / lambda) u_ij``.

    The paper writes ``exp(-d)``; ``length_scale = 1 m`` reproduces it literally with d in
    metres. ``d`` is clamped at 0 so the escape speed never exceeds ``v_m``.
    """

    v_m: float = default("v_m")
    """Maximum escape speed [m/s] (paper: 20 in section 6.2)."""
    length_scale: float = default("length_scale")
    """Decay length lambda [m] (paper, literally: 1 m)."""
    name: ClassVar[str] = "escape-velocity"
    kernel_code: ClassVar[int] = K.OBJ_ESCAPE

    def __post_init__(self) -> None:
        param("v_m").check(self.v_m)
        param("length_scale").check(self.length_scale, "length_scale (lambda)")

    def kernel_prm(self) -> tuple[float, float, float]:
        return float(self.v_m), float(self.length_scale), 0.0


@dataclass(frozen=True)
class MinDistance(_Compiled):
    """Sum of minimum distances, Eq. (1): ``f = sum d_ij``, maximised, ``g = k grad f``.

    ``s(d) = k`` for every pair: every obstacle pushes equally hard, near or far.
    """

    gain: float = default("gain")
    """Scalar gain k of Eq. (16) [m/s]."""
    name: ClassVar[str] = "min-distance"
    kernel_code: ClassVar[int] = K.OBJ_MIN

    def __post_init__(self) -> None:
        param("gain").check(self.gain)

    def kernel_prm(self) -> tuple[float, float, float]:
        return float(self.gain), 0.0, 0.0


@dataclass(frozen=True)
class SquaredDistance(_Compiled):
    """Sum of squared minimum distances: ``f = sum d_ij^2``, maximised, ``s(d) = 2 k d``.

    Far obstacles dominate (the paper's criticism). ``d`` is clamped at 0 so a penetrating
    pair never pulls the link further in.
    """

    gain: float = default("gain")
    """Scalar gain k of Eq. (16) [1/s]."""
    name: ClassVar[str] = "squared-distance"
    kernel_code: ClassVar[int] = K.OBJ_SQUARED

    def __post_init__(self) -> None:
        param("gain").check(self.gain)

    def kernel_prm(self) -> tuple[float, float, float]:
        return float(self.gain), 0.0, 0.0


@dataclass(frozen=True)
class ReciprocalDistance(_Compiled):
    """Sum of reciprocal distances: ``f = sum 1/d_ij``, minimised, ``s(d) = k / d^2``.

    The paper's section 6.1 baseline ("(d2/d2^2) + (d1/d1^2) as the gradient"). Unbounded as
    d -> 0, so d is clamped at ``d_min``.
    """

    gain: float = default("gain")
    """Scalar gain k of Eq. (16) [m^3/s]."""
    d_min: float = default("d_min")
    """Distance below which 1/d^2 is held constant [m]."""
    name: ClassVar[str] = "reciprocal"
    kernel_code: ClassVar[int] = K.OBJ_RECIPROCAL

    def __post_init__(self) -> None:
        param("gain").check(self.gain)
        param("d_min").check(self.d_min)

    def kernel_prm(self) -> tuple[float, float, float]:
        return float(self.gain), float(self.d_min), 0.0


@dataclass(frozen=True)
class BarrierQp(_Compiled):
    """The control-barrier QP (``cbf-qp``): no obstacle term in g (the null space only damps
    self-motion through K_N); each step a QP keeps the command closest, in the metric of M plus
    ``task_weight`` times the tip's acceleration error, to what Eq. (11)-(13) command, subject to
    a barrier on every pair distance in range and the arm's limits (:mod:`robot.qp`,
    :mod:`robot.kernels.barrier`).

    ``escape_speed`` is zero: the obstacles act through the QP's constraints, not through g.
    """

    k1: float = default("cbf_k1")
    """Barrier damping [1/s]."""
    k2: float = default("cbf_k2")
    """Barrier stiffness [1/s^2]."""
    d_safe: float = default("d_safe")
    """Clearance kept to every obstacle [m]."""
    influence: float = default("cbf_influence")
    """Pair distance below which a link-obstacle pair enters the QP [m]."""
    slack_weight: float = default("slack_weight")
    """Linear penalty on the slack [N·m·s^2/m]."""
    task_weight: float = default("task_weight")
    """Weight of the task acceleration error in the cost [kg]."""
    name: ClassVar[str] = "cbf-qp"
    kernel_code: ClassVar[int] = K.OBJ_NONE

    def __post_init__(self) -> None:
        param("cbf_k1").check(self.k1, "k1")
        param("cbf_k2").check(self.k2, "k2")
        param("d_safe").check(self.d_safe)
        param("cbf_influence").check(self.influence, "influence")
        param("slack_weight").check(self.slack_weight)
        param("task_weight").check(self.task_weight)
        if self.influence <= self.d_safe:
            raise InvalidParameter(
                f"influence ({self.influence:g} m) must exceed d_safe ({self.d_safe:g} m): "
                "a pair must enter the QP before it reaches the safe distance"
            )

    def kernel_prm(self) -> tuple[float, float, float]:
        return 0.0, 0.0, 0.0


METHODS: dict[str, type] = {
    cls.name: cls for cls in (EscapeVelocity, ReciprocalDistance, MinDistance, SquaredDistance, BarrierQp)
}
"""Objective classes by their result-file name."""


def make_objective(method: str, **kwargs: float) -> Objective:
    """Build an objective by name; unknown keyword arguments for that method are ignored.

    Raises:
        InvalidParameter: unknown method or out-of-range value.
    """
    try:
        cls = METHODS[method]
    except KeyError:
        raise InvalidParameter(f"method must be one of {sorted(METHODS)}, got {method!r}") from None
    fields = {f for f in cls.__dataclass_fields__ if not f.startswith("_") and f != "name"}
    return cls(**{k: v for k, v in kwargs.items() if k in fields})


@dataclass(frozen=True)
class ReferencedEscapeVelocity(_Compiled):
    """Eq. (18) parametrised by its speed at a reference distance instead of by ``v_m``:
    ``s(d) = v_ref exp(-(d - d_ref) / lambda)``, i.e. :class:`EscapeVelocity` with
    ``v_m = v_ref exp(d_ref / lambda)``.

    Short length scales need ``v_m`` far beyond :class:`EscapeVelocity`'s range (at
    lambda = 1 mm and d_ref = 0.1 m, ``v_m = v_ref e^100``); this form evaluates the same law
    without forming that number. ``d`` is clamped at 0 as in :class:`EscapeVelocity`.
    """

    v_ref: float = default("v_ref")
    """Escape speed at ``d = d_ref`` [m/s]."""
    length_scale: float = default("length_scale")
    """Decay length lambda [m]."""
    d_ref: float = default("d_ref")
    """Reference distance [m]."""
    name: ClassVar[str] = "escape-velocity"
    kernel_code: ClassVar[int] = K.OBJ_REFERENCED

    def __post_init__(self) -> None:
        param("v_ref").check(self.v_ref)
        param("length_scale").check(self.length_scale, "length_scale (lambda)")
        param("d_ref").check(self.d_ref)
        if self.d_ref / self.length_scale > 700.0:
            raise InvalidParameter("d_ref / lambda must be at most 700 (v_m would overflow)")

    @property
    def v_m(self) -> float:
        """The equivalent maximum escape speed of Eq. (18) [m/s]."""
        return float(self.v_ref * np.exp(self.d_ref / self.length_scale))

    def kernel_prm(self) -> tuple[float, float, float]:
        return float(self.v_ref), float(self.length_scale), float(self.d_ref)
