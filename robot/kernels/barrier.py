"""The control-barrier QP's compiled halves: its matrices from the step's pairs, and the command
from its solution.

The method ``cbf-qp`` filters what Eq. (11)-(13) command with no obstacle term (``g = 0``, the
null space only damps self-motion through K_N): ``qdd_11``. The cost weighs a change of the tip's
acceleration ``J (qdd - qdd_11)`` by ``w_t`` (``task_weight``) beside the M-weighted change, so
that the QP clears an obstacle through self-motion where it can and gives up tracking only where
it must. Each step solves, over
``x = (qdd, sigma)``,

    min  1/2 (qdd - qdd_11)^T (M + w_t J^T J) (qdd - qdd_11) + 1/2 eps sigma^2 + w sigma
    s.t. u^T J_c qdd + sigma >= -u^T Jdot_c v + u^T a_o - k1 d_dot - k2 (d - d_safe)   (every pair in range)
         lo <= qdd <= hi                          (position limits with braking, speed limits)
         -tau_max - N <= M qdd <= tau_max - N      (torque limits, tau = M qdd + N)
         sigma >= 0

The barrier row is the second-order condition ``d_dd + k1 d_dot + k2 (d - d_safe) >= 0`` with
``d_dot = u^T (J_c v - v_o)`` and ``d_dd = u^T (J_c qdd + Jdot_c v - a_o) + drift terms``, where
``c`` is the closest point on the primitive's axis (a point fixed on the link at this instant)
and ``u`` the unit direction from the obstacle (or the other primitive) to it. For a link and an
obstacle the drift terms are written out exactly (:func:`obstacle_pair_terms`: the closest point
sliding along a turning link, the direction turning); leaving them out, as the usual form of
this constraint does, let a turning link come 3 mm inside d_safe on the tests' scenes. For a
self pair they are left out (two sliding points).
With ``k1 = p1 + p2`` and ``k2 = p1 p2`` the row is the exponential barrier whose set
``d_dot + p1 (d - d_safe) >= 0`` is kept invariant. A pair whose distance no joint's
acceleration changes (the base column, turning about its own axis) gets no row: no command can
move it away, and its row could only ever be met by slack.

The slack ``sigma`` [m/s^2] enters every barrier row alike. :class:`robot.qp.BarrierFilter`
first solves with ``sigma`` held at 0 (the barriers hard) and relaxes it only when that QP has no
solution; then ``w`` trades the barriers' shortfall against the cost, and the small quadratic
weight keeps the Hessian positive definite. The solver's variable is ``s = w sigma`` (its
multiplier 1 rather than ``w``: the residuals stay within reach of the tolerance).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from robot.kernels.control import task_jacobian
from robot.kernels.layout import (
    C_QP_FAILED_STEPS,
    C_QP_MAX_SLACK,
    C_QP_MAX_VIOLATION,
    C_QP_MIN_CLEARANCE,
    C_QP_SLACK_STEPS,
    G_NJ,
    G_RADIUS,
    P_A_MAX,
    P_AXES,
    P_CBF_D_SAFE,
    P_CBF_INFLUENCE,
    P_CBF_K1,
    P_CBF_K2,
    P_CBF_SLACK_WEIGHT,
    P_CBF_TASK_WEIGHT,
    P_DT,
    P_LIMIT_MARGIN,
    P_M,
    P_NV,
    P_SELF_INFLUENCE,
    P_TOOL_NJ,
    P_TORQUE_SAT,
    PAIR_D,
    PAIR_U,
    PT_DJ,
    PT_J,
    PT_M,
    PT_N,
    QP_FAILED,
    QP_SLACKED,
    QP_SOLVED,
    S_QP_ITER,
    S_QP_MIN_D,
    S_QP_ROWS,
    S_QP_SHORTFALL,
    S_QP_SLACK,
    S_QP_STATUS,
    S_X,
    SELF_D,
    SELF_D_SAFE_FRACTION,
    SELF_PA,
    SELF_PB,
    SELF_U,
    V_QDD,
    V_TAU,
    FloatArray,
    _jit,
    _views,
    _voidptr,
)
from robot.kernels.limits import acceleration_box
from robot.kernels.pairs import primitive_segments

SLACK_EPS = 1.0
"""Quadratic weight of the slack [N·m·s^4/m^2]: only to keep the Hessian positive definite."""
ROW_EPS = 1e-9
"""Norm of a barrier row's joint part [m/rad] below which no joint moves the pair: no row."""
SLACK_TOL = 1e-4
"""Slack [m/s^2] above which a step counts as relaxed (below it the relaxation moves a distance
by less than 0.1 um in a 1 ms step; the count then does not hang on the solver's last digits)."""


def rows_of(n_prim: int, n_obs: int, n_self: int, nv: int) -> tuple[int, int]:
    """``(variables, most inequality rows)`` of the QP: qdd and the slack; a barrier per pair (at
    most), the joint box, the torque rows and the slack's sign."""
    return nv + 1, n_prim * n_obs + n_self + 2 * nv + 1


@_jit
def point_motion(
    J6: FloatArray, dJ6: FloatArray, nj: int, c: FloatArray, v: FloatArray, Jc: FloatArray, vel: FloatArray,
    acc: FloatArray, omega: FloatArray,
) -> None:  # fmt: skip
    """Linear Jacobian, velocity and velocity-product acceleration of a point fixed on a link.

    ``J6``/``dJ6`` are Pinocchio's world-frame joint twists and their time variation (linear
    rows first); the link is carried by the first ``nj`` joints.

    Args:
        c: The point, world frame ``(3,)`` [m].
        Jc: Output ``(3, nv)``: ``J_c[:, j] = v_j + w_j x c`` (zero past ``nj``).
        vel: Output ``(3,)`` ``J_c v`` [m/s].
        acc: Output ``(3,)`` ``Jdot_c v`` [m/s^2]: ``sum_j (dv_j + dw_j x c) v_j + omega x vel``.
        omega: Output ``(3,)``: the link's angular velocity [rad/s].
    """
    nv = Jc.shape[1]
    w0 = w1 = w2 = 0.0
    for r in range(3):
        vel[r] = 0.0
        acc[r] = 0.0
    for j in range(nv):
        if j >= nj:
            Jc[0, j] = Jc[1, j] = Jc[2, j] = 0.0
            continue
        a0, a1, a2 = J6[3, j], J6[4, j], J6[5, j]
        Jc[0, j] = J6[0, j] + a1 * c[2] - a2 * c[1]
        Jc[1, j] = J6[1, j] + a2 * c[0] - a0 * c[2]
        Jc[2, j] = J6[2, j] + a0 * c[1] - a1 * c[0]
        b0, b1, b2 = dJ6[3, j], dJ6[4, j], dJ6[5, j]
        acc[0] += (dJ6[0, j] + b1 * c[2] - b2 * c[1]) * v[j]
        acc[1] += (dJ6[1, j] + b2 * c[0] - b0 * c[2]) * v[j]
        acc[2] += (dJ6[2, j] + b0 * c[1] - b1 * c[0]) * v[j]
        w0 += a0 * v[j]
        w1 += a1 * v[j]
        w2 += a2 * v[j]
        for r in range(3):
            vel[r] += Jc[r, j] * v[j]
    acc[0] += w1 * vel[2] - w2 * vel[1]
    acc[1] += w2 * vel[0] - w0 * vel[2]
    acc[2] += w0 * vel[1] - w1 * vel[0]
    omega[0], omega[1], omega[2] = w0, w1, w2


@_jit
def obstacle_pair_terms(
    J6: FloatArray, dJ6: FloatArray, nj: int, seg: FloatArray, rk: float, d: float, u: FloatArray,
    o: FloatArray, motion: FloatArray, v: FloatArray, Jrow: FloatArray, work: FloatArray,
) -> tuple[float, float]:  # fmt: skip
    """``d_dot`` and the drift of ``d_dd = Jrow . qdd + drift`` for a capsule and a sphere, exactly.

    With ``r = c - o`` from the sphere's centre to the closest axis point ``c = a + s e``
    (``e = b - a``), ``rho = |r|`` and ``u = r / rho``: ``d_dot = u . (v_c - v_o)`` and

        d_dd = u . (a_c - a_o) + 2 s_dot u . (omega x e) + (|r_dot|^2 - (u . r_dot)^2) / rho,

    ``a_c = J_c qdd + Jdot_c v`` the acceleration of the material point at ``c``,
    ``r_dot = v_c - v_o + s_dot e`` and, while ``c`` is inside the segment, ``s_dot =
    -((omega x e) . r + e . (v_c - v_o)) / |e|^2`` (zero at an end or for a sphere). The last two
    terms are the closest point sliding along a turning link and the direction ``u`` turning.

    Args:
        seg: The capsule's axis end points ``(6,)`` [m]; ``rk`` its radius, ``d`` the pair distance, ``u``
            the unit direction from the sphere to the capsule, ``o`` the sphere's centre.
        motion: The sphere's velocity and acceleration ``(6,)``.
        Jrow: Output ``(nv,)``: ``u^T J_c``.
        work: Scratch ``(3, nv + 4)``.
    """
    nv = Jrow.shape[0]
    e0, e1, e2 = seg[3] - seg[0], seg[4] - seg[1], seg[5] - seg[2]
    ee = e0 * e0 + e1 * e1 + e2 * e2
    s = 0.0
    if ee > 0.0:
        s = ((o[0] - seg[0]) * e0 + (o[1] - seg[1]) * e1 + (o[2] - seg[2]) * e2) / ee
        s = min(max(s, 0.0), 1.0)
    c = work[:, nv]
    c[0], c[1], c[2] = seg[0] + s * e0, seg[1] + s * e1, seg[2] + s * e2
    rho = math.sqrt((c[0] - o[0]) ** 2 + (c[1] - o[1]) ** 2 + (c[2] - o[2]) ** 2)
    Jc, vel, acc, om = work[:, :nv], work[:, nv + 1], work[:, nv + 2], work[:, nv + 3]
    point_motion(J6, dJ6, nj, c, v, Jc, vel, acc, om)
    for j in range(nv):
        Jrow[j] = u[0] * Jc[0, j] + u[1] * Jc[1, j] + u[2] * Jc[2, j]
    w0, w1, w2 = vel[0] - motion[0], vel[1] - motion[1], vel[2] - motion[2]
    d_dot = u[0] * w0 + u[1] * w1 + u[2] * w2
    drift = u[0] * (acc[0] - motion[3]) + u[1] * (acc[1] - motion[4]) + u[2] * (acc[2] - motion[5])
    if ee > 0.0 and 0.0 < s < 1.0:
        de0, de1, de2 = om[1] * e2 - om[2] * e1, om[2] * e0 - om[0] * e2, om[0] * e1 - om[1] * e0
        u_de = u[0] * de0 + u[1] * de1 + u[2] * de2
        s_dot = -(rho * u_de + e0 * w0 + e1 * w1 + e2 * w2) / ee
        drift += 2.0 * s_dot * u_de
        w0, w1, w2 = w0 + s_dot * e0, w1 + s_dot * e1, w2 + s_dot * e2
    if rho > 1e-9:
        u_w = u[0] * w0 + u[1] * w1 + u[2] * w2
        drift += (w0 * w0 + w1 * w1 + w2 * w2 - u_w * u_w) / rho
    return d_dot, drift


@_jit
def _barrier_row(
    C: FloatArray, lo: FloatArray, up: FloatArray, row: int, Jrow: FloatArray, d_dot: float, drift: float,
    d: float, d_safe: float, k1: float, k2: float, w: float,
) -> bool:  # fmt: skip
    """Row ``Jrow qdd + s / w >= -drift - k1 d_dot - k2 (d - d_safe)`` (``d_dd = Jrow qdd + drift``);
    no row (returns False) when no joint's acceleration changes ``d`` (``|Jrow| < ROW_EPS``)."""
    nv = Jrow.shape[0]
    norm = 0.0
    for j in range(nv):
        C[row, j] = Jrow[j]
        norm += Jrow[j] * Jrow[j]
    if math.sqrt(norm) < ROW_EPS:
        return False
    C[row, nv] = 1.0 / w
    lo[row] = -drift - k1 * d_dot - k2 * (d - d_safe)
    up[row] = np.inf
    return True


@_jit
def qp_assemble(
    ptrs: npt.NDArray[np.int64],
    prm: FloatArray,
    geo: FloatArray,
    pair_index: FloatArray,
    obstacles: FloatArray,
    motion: FloatArray,
    limits: FloatArray,
    state: FloatArray,
    out: FloatArray,
    H: FloatArray,
    gq: FloatArray,
    C: FloatArray,
    lo: FloatArray,
    up: FloatArray,
) -> int:
    """The QP's matrices after :func:`robot.kernels.step.control_step` wrote ``qdd_11`` and the pairs.

    Args:
        obstacles: Obstacle centres and radii ``(n_obs, 4)`` [m].
        motion: Obstacle velocities and accelerations ``(n_obs, 6)`` [m/s, m/s^2].
        H, gq: Cost ``(nv + 1, nv + 1)``, ``(nv + 1,)``.
        C, lo, up: Inequality rows (room for ``n_in`` of :func:`rows_of`, ``nv + 1`` columns) and
            their bounds: the barrier rows of the pairs in range first, then the joint box, the
            torque rows and the slack's sign; the rows past those are left as they were.

    Returns:
        The number of barrier rows written (the QP has that plus ``2 nv + 1`` rows).
    """
    nv = int(prm[P_NV])
    n_obs = motion.shape[0]
    st, _, _, vecs, scal, pairs, self_out = _views(prm, geo, pair_index, n_obs, state, out)
    J6 = numba.farray(_voidptr(ptrs[PT_J]), (6, nv), np.float64)
    dJ6 = numba.farray(_voidptr(ptrs[PT_DJ]), (6, nv), np.float64)
    M = numba.farray(_voidptr(ptrs[PT_M]), (nv, nv), np.float64)
    N = numba.carray(_voidptr(ptrs[PT_N]), (nv,), np.float64)
    v = st[1]
    qdd11 = vecs[V_QDD]
    w = prm[P_CBF_SLACK_WEIGHT]
    # the cost's metric: M (crba fills its upper triangle) plus the task weight times J^T J
    m = int(prm[P_M])
    J, Jd = np.empty((m, nv)), np.empty((m, nv))
    x = scal[S_X : S_X + 3]
    task_jacobian(J6, dJ6, x, int(prm[P_TOOL_NJ]), prm[P_AXES : P_AXES + m], v, J, Jd)
    wt = prm[P_CBF_TASK_WEIGHT]
    for i in range(nv):
        for j in range(nv):
            jtj = 0.0
            for r in range(m):
                jtj += J[r, i] * J[r, j]
            H[i, j] = M[min(i, j), max(i, j)] + wt * jtj
        H[i, nv] = H[nv, i] = 0.0
    H[nv, nv] = SLACK_EPS / (w * w)  # the variable is s = w sigma (see the module docstring)
    for i in range(nv):
        acc = 0.0
        for j in range(nv):
            acc += H[i, j] * qdd11[j]
        gq[i] = -acc
    gq[nv] = 1.0
    k1, k2 = prm[P_CBF_K1], prm[P_CBF_K2]
    d_safe, reach = prm[P_CBF_D_SAFE], prm[P_CBF_INFLUENCE]
    self_reach = prm[P_SELF_INFLUENCE]
    Ja, Jb = np.empty((3, nv)), np.empty((3, nv))
    va, vb, aa, ab, om = np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    c, u = np.empty(3), np.empty(3)
    Jrow, work = np.empty(nv), np.empty((3, nv + 4))
    seg = np.empty((geo.shape[0], 6))
    primitive_segments(geo, ptrs, seg)
    row = 0
    min_d, shortfall = np.inf, -np.inf
    for k in range(geo.shape[0]):
        nj = min(int(geo[k, G_NJ]), nv)
        rk = geo[k, G_RADIUS]
        for j in range(n_obs):
            d = pairs[k, j, PAIR_D]
            if d < reach and nj > 0:  # in range, and on a primitive some joint carries
                for r in range(3):
                    u[r] = pairs[k, j, PAIR_U + r]
                d_dot, drift = obstacle_pair_terms(
                    J6, dJ6, nj, seg[k], rk, d, u, obstacles[j], motion[j], v, Jrow, work
                )
                if _barrier_row(C, lo, up, row, Jrow, d_dot, drift, d, d_safe, k1, k2, w):
                    row += 1
                    min_d = min(min_d, d)
                    shortfall = max(shortfall, d_safe - d)
    for s in range(pair_index.shape[0]):
        d = self_out[s, SELF_D]
        if d < self_reach:  # the two material points' relative motion (the sliding terms are left out here)
            ka, kb = int(pair_index[s, 0]), int(pair_index[s, 1])
            for r in range(3):
                u[r] = self_out[s, SELF_U + r]
            for r in range(3):
                c[r] = self_out[s, SELF_PA + r] + geo[ka, G_RADIUS] * u[r]
            point_motion(J6, dJ6, min(int(geo[ka, G_NJ]), nv), c, v, Ja, va, aa, om)
            for r in range(3):
                c[r] = self_out[s, SELF_PB + r] - geo[kb, G_RADIUS] * u[r]
            point_motion(J6, dJ6, min(int(geo[kb, G_NJ]), nv), c, v, Jb, vb, ab, om)
            d_dot, drift = 0.0, 0.0
            for r in range(3):
                d_dot += u[r] * (va[r] - vb[r])
                drift += u[r] * (aa[r] - ab[r])
            for j in range(nv):
                Jrow[j] = u[0] * (Ja[0, j] - Jb[0, j]) + u[1] * (Ja[1, j] - Jb[1, j]) + u[2] * (Ja[2, j] - Jb[2, j])
            self_safe = SELF_D_SAFE_FRACTION * self_reach
            if _barrier_row(C, lo, up, row, Jrow, d_dot, drift, d, self_safe, k1, k2, w):
                row += 1
                shortfall = max(shortfall, self_safe - d)
    active = row
    # joint box: position limits with braking and speed limits (robot.kernels.limits)
    box_lo, box_hi = np.empty(nv), np.empty(nv)
    acceleration_box(st[0], v, limits, prm[P_LIMIT_MARGIN], prm[P_A_MAX], prm[P_DT], box_lo, box_hi)
    for i in range(nv):
        for j in range(nv + 1):
            C[row, j] = 0.0
        C[row, i] = 1.0
        lo[row], up[row] = box_lo[i], box_hi[i]
        row += 1
    # torques: tau = M qdd + N within the effort limits
    for i in range(nv):
        for j in range(nv):
            C[row, j] = M[min(i, j), max(i, j)]
        C[row, nv] = 0.0
        lo[row] = -limits[2, i] - N[i]
        up[row] = limits[2, i] - N[i]
        row += 1
    for j in range(nv):
        C[row, j] = 0.0
    C[row, nv] = 1.0
    lo[row], up[row] = 0.0, np.inf
    scal[S_QP_ROWS] = active
    scal[S_QP_MIN_D] = min_d
    scal[S_QP_SHORTFALL] = shortfall
    return active


@_jit
def qp_apply(
    ptrs: npt.NDArray[np.int64],
    prm: FloatArray,
    geo: FloatArray,
    pair_index: FloatArray,
    n_obs: int,
    limits: FloatArray,
    state: FloatArray,
    out: FloatArray,
    x: FloatArray,
    solved: bool,
    iterations: int,
) -> None:
    """The command from the QP's solution ``x = (qdd, sigma)``: ``tau = M qdd + N``.

    When the solver failed, the command is ``qdd_11`` clipped into the joint box instead and the
    step is marked ``QP_FAILED``.
    """
    nv = int(prm[P_NV])
    st, _, _, vecs, scal, _, _ = _views(prm, geo, pair_index, n_obs, state, out)
    M = numba.farray(_voidptr(ptrs[PT_M]), (nv, nv), np.float64)
    N = numba.carray(_voidptr(ptrs[PT_N]), (nv,), np.float64)
    qdd, tau = vecs[V_QDD], vecs[V_TAU]
    ok = solved
    for j in range(nv + 1):
        ok = ok and math.isfinite(x[j])
    if ok:
        for j in range(nv):
            qdd[j] = x[j]
        sigma = max(x[nv], 0.0) / prm[P_CBF_SLACK_WEIGHT]
        scal[S_QP_SLACK] = sigma
        scal[S_QP_STATUS] = QP_SLACKED if sigma > SLACK_TOL else QP_SOLVED
    else:
        box_lo, box_hi = np.empty(nv), np.empty(nv)
        acceleration_box(st[0], st[1], limits, prm[P_LIMIT_MARGIN], prm[P_A_MAX], prm[P_DT], box_lo, box_hi)
        for j in range(nv):
            qdd[j] = min(max(qdd[j], box_lo[j]), box_hi[j])
        scal[S_QP_SLACK] = np.nan
        scal[S_QP_STATUS] = QP_FAILED
    scal[S_QP_ITER] = iterations
    for i in range(nv):
        acc = N[i]
        for j in range(nv):
            acc += M[min(i, j), max(i, j)] * qdd[j]
        tau[i] = acc
        if prm[P_TORQUE_SAT] > 0.0:
            tau[i] = min(max(tau[i], -limits[2, i]), limits[2, i])


@_jit
def count_qp(prm: FloatArray, scal: FloatArray, clock: FloatArray) -> None:
    """The QP's run counters: relaxed and failed steps, the largest slack, and on steps solved
    without slack the smallest distance of a pair in range and the largest shortfall below its
    safe distance (pairs no joint can move are not the QP's to keep, see :func:`qp_assemble`)."""
    status = int(scal[S_QP_STATUS])
    if status == QP_SLACKED:
        clock[C_QP_SLACK_STEPS] += 1.0
        clock[C_QP_MAX_SLACK] = max(clock[C_QP_MAX_SLACK], scal[S_QP_SLACK])
    elif status == QP_FAILED:
        clock[C_QP_FAILED_STEPS] += 1.0
    elif status == QP_SOLVED:
        clock[C_QP_MIN_CLEARANCE] = min(clock[C_QP_MIN_CLEARANCE], scal[S_QP_MIN_D])
        clock[C_QP_MAX_VIOLATION] = max(clock[C_QP_MAX_VIOLATION], scal[S_QP_SHORTFALL])


__all__ = ["SLACK_EPS", "SLACK_TOL", "count_qp", "point_motion", "qp_apply", "qp_assemble", "rows_of"]
