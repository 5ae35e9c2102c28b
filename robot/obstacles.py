"""Sphere obstacles: centres, radii and how they move, validated once at the boundary."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from robot.errors import InvalidParameter
from robot.params import param

FloatArray = npt.NDArray[np.float64]

MAX_OBSTACLES = 200
"""Upper bound on obstacles per simulation."""


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Sphere obstacles.

    Attributes:
        centres: ``(n, 3)`` [m].
        radii: ``(n,)`` [m] (0 = the paper's point obstacles).
        table: ``(n, 4)`` centre and radius, as the kernels read them.
        velocities: ``(n, 3)`` [m/s]: how each obstacle moves (zeros for static ones). The
            paper's step reads positions only; the motion reaches it through the positions
            (a scripted motion or a smoothed drag updates them every step). The barrier QP
            (``cbf-qp``) reads velocities and accelerations in its barrier rows.
        accelerations: ``(n, 3)`` [m/s^2].
        motion: ``(n, 6)`` velocity and acceleration, as the QP's kernel reads them.
    """

    centres: FloatArray
    radii: FloatArray
    table: FloatArray = field(repr=False)
    velocities: FloatArray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    accelerations: FloatArray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    motion: FloatArray = field(repr=False, default_factory=lambda: np.zeros((0, 6)))

    @staticmethod
    def of(
        centres: object,
        radii: object | None = None,
        velocities: object | None = None,
        accelerations: object | None = None,
    ) -> Obstacles:
        """Validate and build; ``radii``, ``velocities`` and ``accelerations`` default to zeros.

        Raises:
            InvalidParameter: not numbers, not ``(n, 3)``, more than ``MAX_OBSTACLES``, a
                centre coordinate or a radius outside the parameter table's range (NaN and
                inf included).
        """
        try:
            c = np.array(centres, dtype=float)
            r = np.zeros(c.size // 3) if radii is None else np.array(radii, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise InvalidParameter(f"obstacle centres and radii must be numbers, got {centres!r}, {radii!r}") from None
        if c.size % 3 or (c.ndim > 1 and c.shape[-1] != 3):
            raise InvalidParameter(f"obstacle centres must have shape (n, 3) [m], got shape {c.shape}")
        c = c.reshape(-1, 3)
        if len(r) != len(c):
            raise InvalidParameter(f"got {len(c)} obstacle centres but {len(r)} radii")
        if len(c) > MAX_OBSTACLES:
            raise InvalidParameter(f"at most {MAX_OBSTACLES} obstacles, got {len(c)}")
        pc, pr = param("obstacle_coordinate"), param("obstacle_radius")
        ok_c = np.isfinite(c) & (c >= pc.lo) & (c <= pc.hi)
        if not ok_c.all():
            bad = c[~ok_c.all(axis=1)][0]
            raise InvalidParameter(
                f"obstacle centres must be finite and in [{pc.lo:g}, {pc.hi:g}] m per axis, got {tuple(bad.tolist())}"
            )
        ok_r = np.isfinite(r) & (r >= pr.lo) & (r <= pr.hi)
        if not ok_r.all():
            raise InvalidParameter(f"obstacle radii must be in [{pr.lo:g}, {pr.hi:g}] m, got {r[~ok_r][0]}")
        w = _vectors("velocities", velocities, c, 100.0, "m/s")
        a = _vectors("accelerations", accelerations, c, 1e4, "m/s^2")
        table = np.ascontiguousarray(np.column_stack([c, r]).reshape(-1, 4))
        return Obstacles(c, r, table, w, a, np.ascontiguousarray(np.hstack([w, a]).reshape(-1, 6)))

    def __len__(self) -> int:
        return len(self.radii)


def _vectors(name: str, value: object, c: FloatArray, bound: float, unit: str) -> FloatArray:
    """``value`` as ``c``'s shape of finite numbers within ``+-bound`` (zeros when None)."""
    try:
        w = np.zeros_like(c) if value is None else np.array(value, dtype=float).reshape(-1, 3)
    except (TypeError, ValueError):
        raise InvalidParameter(f"obstacle {name} must be (n, 3) numbers [{unit}], got {value!r}") from None
    if w.shape != c.shape or not np.isfinite(w).all() or (np.abs(w) > bound).any():
        raise InvalidParameter(
            f"obstacle {name} must be {len(c)} finite 3-vectors in [-{bound:g}, {bound:g}] {unit}, got {value!r}"
        )
    return w


NO_OBSTACLES = Obstacles.of(np.zeros((0, 3)))


__all__ = ["MAX_OBSTACLES", "NO_OBSTACLES", "Obstacles"]
