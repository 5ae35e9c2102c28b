"""Stage 2 of the step: escape speeds and the sub-task vector g of Eq. (17)-(18)."""

from __future__ import annotations

import math

import numpy as np

from robot.kernels.layout import (
    G_NJ,
    OBJ_ESCAPE,
    OBJ_MIN,
    OBJ_NONE,
    OBJ_RECIPROCAL,
    OBJ_REFERENCED,
    P_OBJ,
    P_OBJ_A,
    P_OBJ_B,
    P_OBJ_C,
    P_SELF_INFLUENCE,
    PAIR_D,
    PAIR_P,
    PAIR_U,
    SELF_D,
    SELF_PA,
    SELF_PB,
    SELF_U,
    FloatArray,
    _jit,
)


# ---------------------------------------------------------------------------------------
# Stage 2: escape speeds and the sub-task vector of Eq. (17).
@_jit
def escape_speed(code: int, a: float, b: float, c: float, d: float) -> float:
    """Speed ``s(d)`` along the escape direction of one pair; see :mod:`robot.objectives`.

    ``(a, b, c)`` are the objective's own parameters, in the order its ``kernel_prm`` gives.
    """
    if code == OBJ_ESCAPE:  # Eq. (18): v_m exp(-d / lambda), d clamped at 0
        return a * math.exp(-max(d, 0.0) / b)
    if code == OBJ_REFERENCED:  # the same law through its speed at d_ref
        return a * math.exp(-(max(d, 0.0) - c) / b)
    if code == OBJ_RECIPROCAL:  # k / d^2, d clamped at d_min
        dc = max(d, b)
        return a / (dc * dc)
    if code == OBJ_MIN:  # k: Eq. (1)
        return a
    if code == OBJ_NONE:  # no obstacle term (the QP method handles the obstacles)
        return 0.0
    return 2.0 * a * max(d, 0.0)  # squared distance: 2 k d


@_jit
def escape_speeds(code: int, a: float, b: float, c: float, d: FloatArray, out: FloatArray) -> None:
    """:func:`escape_speed` over a flat array of distances."""
    for i in range(d.shape[0]):
        out[i] = escape_speed(code, a, b, c, d[i])


@_jit
def _add_wrench(
    f: FloatArray, k: int, s: float, u0: float, u1: float, u2: float, p0: float, p1: float, p2: float
) -> None:
    w0, w1, w2 = s * u0, s * u1, s * u2
    f[k, 0] += w0
    f[k, 1] += w1
    f[k, 2] += w2
    f[k, 3] += p1 * w2 - p2 * w1
    f[k, 4] += p2 * w0 - p0 * w2
    f[k, 5] += p0 * w1 - p1 * w0


@_jit
def subtask_vector(
    J6: FloatArray,
    geo: FloatArray,
    pairs: FloatArray,
    self_out: FloatArray,
    pair_index: FloatArray,
    prm: FloatArray,
    g: FloatArray,
) -> None:
    """Eq. (17): ``g = sum_ij J_cij^T s(d_ij) u_ij`` over obstacle and self pairs.

    ``J_c`` of a point ``p`` fixed on a primitive is ``v_j + w_j x p`` for the joints that
    carry it (``J6`` = world-frame joint twists). So ``J_c^T w = v_j . w + w_j . (p x w)``:
    the pushes ``w = s u`` and their moments ``p x w`` are summed per primitive first.

    A self pair pushes only inside its influence distance ``d_s`` (``P_SELF_INFLUENCE``), faded
    in as ``(1 - d / d_s)^2`` (continuous with its slope, so gdot has no jump): with the paper's
    slowly decaying law every pair would otherwise push at nearly v_m from across the workspace.
    """
    code = int(prm[P_OBJ])
    a, b, c = prm[P_OBJ_A], prm[P_OBJ_B], prm[P_OBJ_C]
    n_prim = geo.shape[0]
    wrench = np.zeros((n_prim, 6))
    for k in range(n_prim):
        for j in range(pairs.shape[1]):
            s = escape_speed(code, a, b, c, pairs[k, j, PAIR_D])
            _add_wrench(
                wrench, k, s, pairs[k, j, PAIR_U], pairs[k, j, PAIR_U + 1], pairs[k, j, PAIR_U + 2],
                pairs[k, j, PAIR_P], pairs[k, j, PAIR_P + 1], pairs[k, j, PAIR_P + 2],
            )  # fmt: skip
    reach = prm[P_SELF_INFLUENCE]
    for i in range(pair_index.shape[0]):
        d = self_out[i, SELF_D]
        if d >= reach:
            continue
        fade = 1.0 - max(d, 0.0) / reach
        s = escape_speed(code, a, b, c, d) * fade * fade
        u0, u1, u2 = self_out[i, SELF_U], self_out[i, SELF_U + 1], self_out[i, SELF_U + 2]
        ka, kb = int(pair_index[i, 0]), int(pair_index[i, 1])
        _add_wrench(wrench, ka, s, u0, u1, u2, self_out[i, SELF_PA], self_out[i, SELF_PA + 1], self_out[i, SELF_PA + 2])
        _add_wrench(
            wrench, kb, -s, u0, u1, u2, self_out[i, SELF_PB], self_out[i, SELF_PB + 1], self_out[i, SELF_PB + 2]
        )
    nv = g.shape[0]
    for j in range(nv):
        g[j] = 0.0
    for k in range(n_prim):
        for j in range(min(int(geo[k, G_NJ]), nv)):
            acc = 0.0
            for r in range(6):
                acc += J6[r, j] * wrench[k, r]
            g[j] += acc
