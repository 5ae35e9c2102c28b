"""Stage 1 of the step: primitive-obstacle and primitive-primitive distances, closest points, directions."""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from robot.kernels.layout import (
    COINCIDENT_EPS,
    G_AXIS,
    G_CENTRE,
    G_HALF,
    G_POSE,
    G_RADIUS,
    PAIR_D,
    PAIR_P,
    PAIR_U,
    PT_POSES,
    SELF_D,
    SELF_PA,
    SELF_PB,
    SELF_U,
    FloatArray,
    _jit,
    _voidptr,
)


# ---------------------------------------------------------------------------------------
# Stage 1: pair distances (the world segments of the primitives come with the pointer table, below).
@_jit
def _perpendicular(a0: float, a1: float, a2: float) -> tuple[float, float, float]:
    """A unit vector perpendicular to ``(a0, a1, a2)``: the one closest to world x (or y)."""
    n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if n <= 0.0:
        return 1.0, 0.0, 0.0
    x0, x1, x2 = a0 / n, a1 / n, a2 / n
    f0, f1 = (1.0, 0.0) if abs(x0) < 0.9 else (0.0, 1.0)
    s = f0 * x0 + f1 * x1
    u0, u1, u2 = f0 - x0 * s, f1 - x1 * s, -x2 * s
    nu = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    return u0 / nu, u1 / nu, u2 / nu


@_jit
def obstacle_pairs(seg: FloatArray, geo: FloatArray, obstacles: FloatArray, pairs: FloatArray) -> None:
    """Capsule-sphere distance of every primitive to every obstacle.

    ``pairs[k, j]`` = (d, closest point on primitive k's surface, unit direction from
    obstacle j to it): moving the primitive along ``u`` increases ``d``. ``d < 0`` when they
    overlap (the point then lies on the axis side).
    """
    for k in range(geo.shape[0]):
        a0, a1, a2 = seg[k, 0], seg[k, 1], seg[k, 2]
        ab0, ab1, ab2 = seg[k, 3] - a0, seg[k, 4] - a1, seg[k, 5] - a2
        abab = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
        rk = geo[k, G_RADIUS]
        for j in range(obstacles.shape[0]):
            o0, o1, o2 = obstacles[j, 0], obstacles[j, 1], obstacles[j, 2]
            t = 0.0
            if abab > 0.0:
                t = ((o0 - a0) * ab0 + (o1 - a1) * ab1 + (o2 - a2) * ab2) / abab
                t = min(max(t, 0.0), 1.0)
            c0, c1, c2 = a0 + t * ab0, a1 + t * ab1, a2 + t * ab2
            d0, d1, d2 = c0 - o0, c1 - o1, c2 - o2
            r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if r > COINCIDENT_EPS:
                u0, u1, u2 = d0 / r, d1 / r, d2 / r
            else:  # centre on the axis: any perpendicular escapes; a fixed, repeatable one
                u0, u1, u2 = _perpendicular(ab0, ab1, ab2)
            pairs[k, j, PAIR_D] = r - rk - obstacles[j, 3]
            pairs[k, j, PAIR_P] = c0 - rk * u0
            pairs[k, j, PAIR_P + 1] = c1 - rk * u1
            pairs[k, j, PAIR_P + 2] = c2 - rk * u2
            pairs[k, j, PAIR_U] = u0
            pairs[k, j, PAIR_U + 1] = u1
            pairs[k, j, PAIR_U + 2] = u2


@_jit
def _closest_params(
    d1: tuple[float, float, float], d2: tuple[float, float, float], r: tuple[float, float, float]
) -> tuple[float, float]:
    """Parameters ``(s, t)`` in [0, 1] of the closest points of segments ``p1 + s d1`` and
    ``p2 + t d2`` with ``r = p1 - p2`` (the clamped solution of the 2x2 normal equations)."""
    a = d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
    e = d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2]
    f = d2[0] * r[0] + d2[1] * r[1] + d2[2] * r[2]
    if a <= 0.0 and e <= 0.0:
        return 0.0, 0.0
    if a <= 0.0:
        return 0.0, min(max(f / e, 0.0), 1.0)
    c = d1[0] * r[0] + d1[1] * r[1] + d1[2] * r[2]
    if e <= 0.0:
        return min(max(-c / a, 0.0), 1.0), 0.0
    b = d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2]
    den = a * e - b * b
    s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > 1e-18 * a * e else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t, s = 0.0, min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    return s, t


@_jit
def self_pairs(seg: FloatArray, geo: FloatArray, pair_index: FloatArray, out: FloatArray) -> None:
    """Capsule-capsule distance of every self-collision pair ``(a, b)`` of ``pair_index``.

    ``out[s]`` = (d, closest point on a's surface, on b's surface, unit direction from b
    to a): moving a along ``u`` (or b along ``-u``) increases ``d``.
    """
    for s in range(pair_index.shape[0]):
        ka, kb = int(pair_index[s, 0]), int(pair_index[s, 1])
        p1 = (seg[ka, 0], seg[ka, 1], seg[ka, 2])
        d1 = (seg[ka, 3] - p1[0], seg[ka, 4] - p1[1], seg[ka, 5] - p1[2])
        p2 = (seg[kb, 0], seg[kb, 1], seg[kb, 2])
        d2 = (seg[kb, 3] - p2[0], seg[kb, 4] - p2[1], seg[kb, 5] - p2[2])
        sa, tb = _closest_params(d1, d2, (p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]))
        c1 = (p1[0] + sa * d1[0], p1[1] + sa * d1[1], p1[2] + sa * d1[2])
        c2 = (p2[0] + tb * d2[0], p2[1] + tb * d2[1], p2[2] + tb * d2[2])
        w0, w1, w2 = c1[0] - c2[0], c1[1] - c2[1], c1[2] - c2[2]
        r = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if r > COINCIDENT_EPS:
            u0, u1, u2 = w0 / r, w1 / r, w2 / r
        else:
            u0, u1, u2 = _perpendicular(d1[0], d1[1], d1[2])
        ra, rb = geo[ka, G_RADIUS], geo[kb, G_RADIUS]
        out[s, SELF_D] = r - ra - rb
        out[s, SELF_PA] = c1[0] - ra * u0
        out[s, SELF_PA + 1] = c1[1] - ra * u1
        out[s, SELF_PA + 2] = c1[2] - ra * u2
        out[s, SELF_PB] = c2[0] + rb * u0
        out[s, SELF_PB + 1] = c2[1] + rb * u1
        out[s, SELF_PB + 2] = c2[2] + rb * u2
        out[s, SELF_U] = u0
        out[s, SELF_U + 1] = u1
        out[s, SELF_U + 2] = u2


@_jit
def _pose(ptrs: npt.NDArray[np.int64], k: int) -> tuple[FloatArray, FloatArray]:
    R = numba.farray(_voidptr(ptrs[PT_POSES + 2 * k]), (3, 3), np.float64)
    p = numba.carray(_voidptr(ptrs[PT_POSES + 2 * k + 1]), (3,), np.float64)
    return R, p


@_jit
def primitive_segments(geo: FloatArray, ptrs: npt.NDArray[np.int64], seg: FloatArray) -> None:
    """World end points ``seg[k] = (a, b)`` of every primitive's axis (``a == b`` for a sphere).

    Args:
        geo: Primitive table ``(P, G_N)``.
        ptrs: Pointer table; its poses are the joints' world placements after forward kinematics.
        seg: Output ``(P, 6)`` [m].
    """
    for k in range(geo.shape[0]):
        R, p = _pose(ptrs, int(geo[k, G_POSE]))
        h = geo[k, G_HALF]
        for i in range(3):
            c = R[i, 0] * geo[k, G_CENTRE] + R[i, 1] * geo[k, G_CENTRE + 1] + R[i, 2] * geo[k, G_CENTRE + 2] + p[i]
            x = R[i, 0] * geo[k, G_AXIS] + R[i, 1] * geo[k, G_AXIS + 1] + R[i, 2] * geo[k, G_AXIS + 2]
            seg[k, i] = c - h * x
            seg[k, 3 + i] = c + h * x
