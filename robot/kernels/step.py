"""The two compiled calls of a step: the controller (stages 1-4) and the plant with its checks and
recorder row (stage 5)."""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from robot.kernels.barrier import count_qp
from robot.kernels.control import (
    computed_torque,
    damped_pinv,
    null_space_error,
    null_space_term,
    null_space_w,
    orientation_error,
    task_acceleration,
    task_jacobian,
)
from robot.kernels.layout import (
    C_AT_LIMIT,
    C_COLLISIONS,
    C_DIVERGED,
    C_HAS_GPREV,
    C_LIMIT_STEPS,
    C_MAX_EXCURSION,
    C_MAX_SPEED_RATIO,
    C_MAX_TORQUE_RATIO,
    C_MAX_TORQUE_STEP,
    C_NS_SCALED_STEPS,
    C_REC_COUNT,
    C_SELF_COLLISIONS,
    C_STEPS,
    C_T,
    C_TASK_SCALED_STEPS,
    C_TORQUE_OVER,
    C_TORQUE_OVER_STEPS,
    C_VMAX,
    G_GROUP,
    ORIENT_NONE,
    P_A_MAX,
    P_AXES,
    P_BACKWARD,
    P_CLAMP,
    P_DAMPING,
    P_DIR_D,
    P_DT,
    P_KN,
    P_KP,
    P_KV,
    P_LIMIT_MARGIN,
    P_LIMITS,
    P_M,
    P_MAX_ERROR,
    P_MAX_SPEED,
    P_N_GROUPS,
    P_NV,
    P_ORIENT,
    P_QP,
    P_REACH,
    P_REACH_CENTRE,
    P_RECORD_EVERY,
    P_ROT_D,
    P_SIGMA,
    P_TOOL_DIR,
    P_TOOL_LOCAL,
    P_TOOL_NJ,
    P_TOOL_POSE,
    P_TOOL_ROT,
    P_TORQUE_SAT,
    PAIR_D,
    PT_A,
    PT_DJ,
    PT_J,
    PT_M,
    PT_N,
    R_DAMPING2,
    R_EN,
    R_ERROR,
    R_FIXED,
    R_NS_SCALE,
    R_ORIENT_ERROR,
    R_QP_SLACK,
    R_QP_STATUS,
    R_SELF_MIN,
    R_T,
    R_TASK_SCALE,
    R_X,
    R_XD,
    S_DAMPING2,
    S_ERROR,
    S_N_SAT,
    S_NS_SCALE,
    S_ORIENT_E,
    S_ORIENT_ERROR,
    S_QP_SLACK,
    S_QP_STATUS,
    S_SIGMA_MIN,
    S_TASK_SCALE,
    S_X,
    S_XD,
    SELF_D,
    ST_GPREV,
    ST_Q,
    ST_TAUPREV,
    ST_V,
    V_E,
    V_EN,
    V_G,
    V_QDD,
    V_TAU,
    FloatArray,
    _jit,
    _views,
    _voidptr,
)
from robot.kernels.limits import acceleration_box, saturate_in_null_space, scale_for_torque
from robot.kernels.pairs import _pose, obstacle_pairs, primitive_segments, self_pairs
from robot.kernels.subtask import subtask_vector
from robot.kernels.task import task_sample


@_jit
def control_step(
    ptrs: npt.NDArray[np.int64],
    prm: FloatArray,
    geo: FloatArray,
    pair_index: FloatArray,
    obstacles: FloatArray,
    task: FloatArray,
    limits: FloatArray,
    state: FloatArray,
    out: FloatArray,
) -> None:
    """The controller of one step, after Pinocchio filled J, dJ, M, N and the joint poses.

    Reads the state (q, v, previous g, clock) and writes the outputs (g, e_N, commanded qdd,
    tau, e; scalars; pair rows) of the flat buffers ``state`` and ``out``.
    """
    nv = int(prm[P_NV])
    st, clock, _, vecs, scal, pairs, self_out = _views(prm, geo, pair_index, obstacles.shape[0], state, out)
    J6 = numba.farray(_voidptr(ptrs[PT_J]), (6, nv), np.float64)
    dJ6 = numba.farray(_voidptr(ptrs[PT_DJ]), (6, nv), np.float64)
    M = numba.farray(_voidptr(ptrs[PT_M]), (nv, nv), np.float64)
    N = numba.carray(_voidptr(ptrs[PT_N]), (nv,), np.float64)
    v = st[ST_V]
    m = int(prm[P_M])
    axes = prm[P_AXES : P_AXES + m]
    dt = prm[P_DT]
    e_o = scal[S_ORIENT_E : S_ORIENT_E + 3]
    # pair distances and Eq. (17)
    seg = np.empty((geo.shape[0], 6))
    primitive_segments(geo, ptrs, seg)
    obstacle_pairs(seg, geo, obstacles, pairs)
    self_pairs(seg, geo, pair_index, self_out)
    g = vecs[V_G]
    subtask_vector(J6, geo, pairs, self_out, pair_index, prm, g)
    gdot = np.zeros(nv)
    if prm[P_BACKWARD] > 0.0 and clock[C_HAS_GPREV] > 0.0:
        for j in range(nv):
            gdot[j] = (g[j] - st[ST_GPREV, j]) / dt
    # the task
    R, p = _pose(ptrs, int(prm[P_TOOL_POSE]))
    x = scal[S_X : S_X + 3]
    for i in range(3):
        x[i] = R[i, 0] * prm[P_TOOL_LOCAL] + R[i, 1] * prm[P_TOOL_LOCAL + 1] + R[i, 2] * prm[P_TOOL_LOCAL + 2] + p[i]
    task_sample(task, clock[C_T], dt, True, scal, S_XD)
    mode = int(prm[P_ORIENT])
    if mode != ORIENT_NONE:
        Rt = np.empty((3, 3))  # tool rotation: joint pose times the tool frame's fixed rotation
        for i in range(3):
            for k in range(3):
                Rt[i, k] = (
                    R[i, 0] * prm[P_TOOL_ROT + 3 * 0 + k]
                    + R[i, 1] * prm[P_TOOL_ROT + 3 * 1 + k]
                    + R[i, 2] * prm[P_TOOL_ROT + 3 * 2 + k]
                )
        scal[S_ORIENT_ERROR] = orientation_error(
            Rt, prm[P_TOOL_DIR : P_TOOL_DIR + 3], prm[P_DIR_D : P_DIR_D + 3],
            prm[P_ROT_D : P_ROT_D + 9].reshape((3, 3)), mode, e_o,
        )  # fmt: skip
    else:
        scal[S_ORIENT_ERROR] = 0.0
    # Eq. (8), (12)-(13), (11)
    J = np.empty((m, nv))
    Jd = np.empty((m, nv))
    task_jacobian(J6, dJ6, x, int(prm[P_TOOL_NJ]), axes, v, J, Jd)
    X = np.empty((m, nv))
    damping2, sigma_min = damped_pinv(J, prm[P_DAMPING], prm[P_SIGMA], X)
    qdd = vecs[V_QDD]
    tau = vecs[V_TAU]
    if prm[P_LIMITS] > 0.0:  # the arm's limits ranked above the sub-task (robot.kernels.limits)
        null_space_error(J, X, g, v, vecs[V_EN])
        w = np.empty(nv)
        null_space_w(J, Jd, X, g, gdot, v, prm[P_KN], w)
        r = np.empty(m)
        err = task_acceleration(J, Jd, x, scal[S_XD : S_XD + 9], axes, v, prm[P_KP], prm[P_KV], e_o, vecs[V_E], r)
        lo, hi = np.empty(nv), np.empty(nv)
        acceleration_box(st[ST_Q], v, limits, prm[P_LIMIT_MARGIN], prm[P_A_MAX], dt, lo, hi)
        q_task, q_null = np.empty(nv), np.empty(nv)
        s_task, alpha_l, n_sat = saturate_in_null_space(J, r, w, lo, hi, prm[P_DAMPING], prm[P_SIGMA], q_task, q_null)
        alpha, beta = scale_for_torque(M, N, limits[2], q_task, q_null, qdd, tau)
        scal[S_TASK_SCALE] = s_task * beta
        scal[S_NS_SCALE] = alpha_l * alpha
        scal[S_N_SAT] = n_sat
    else:
        null_space_term(J, Jd, X, g, gdot, v, prm[P_KN], qdd, vecs[V_EN])
        err = computed_torque(
            J, Jd, X, x, scal[S_XD : S_XD + 9], axes, v, prm[P_KP], prm[P_KV], qdd, M, N, e_o, vecs[V_E], qdd, tau
        )
        scal[S_TASK_SCALE] = 1.0
        scal[S_NS_SCALE] = 1.0
        scal[S_N_SAT] = 0.0
    if prm[P_TORQUE_SAT] > 0.0:  # the plant's actuators saturate at the effort limits
        for j in range(nv):
            tau[j] = min(max(tau[j], -limits[2, j]), limits[2, j])
    scal[S_DAMPING2] = damping2
    scal[S_SIGMA_MIN] = sigma_min
    scal[S_ERROR] = err


# ---------------------------------------------------------------------------------------
# Stage 5: the plant, the checks and the recorder row.
@_jit
def error_bound(prm: FloatArray, x_d: FloatArray) -> float:
    """Tip error [m] beyond which a step counts as diverged.

    A goal outside the reachable ball (centre ``P_REACH_CENTRE``, radius ``P_REACH``) leaves
    an error of at least its distance to that ball however well the loop behaves; only an
    error ``P_MAX_ERROR`` beyond that gap is a divergence.
    """
    d0 = x_d[0] - prm[P_REACH_CENTRE]
    d1 = x_d[1] - prm[P_REACH_CENTRE + 1]
    d2 = x_d[2] - prm[P_REACH_CENTRE + 2]
    gap = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - prm[P_REACH]
    return prm[P_MAX_ERROR] + (gap if gap > 0.0 else 0.0)


@_jit
def record_row(
    rows: FloatArray, i: int, t: float, st: FloatArray, vecs: FloatArray, scal: FloatArray, geo: FloatArray,
    pairs: FloatArray, self_out: FloatArray, n_groups: int,
) -> None:  # fmt: skip
    """One recorder row (state at time ``t``, before the update), in :func:`record_layout` order."""
    nv = st.shape[1]
    n_obs = pairs.shape[1]
    rows[i, R_T] = t
    for c in range(3):
        rows[i, R_X + c] = scal[S_X + c]
        rows[i, R_XD + c] = scal[S_XD + c]
    rows[i, R_ERROR] = scal[S_ERROR]
    en = 0.0
    for j in range(nv):
        en += vecs[V_EN, j] * vecs[V_EN, j]
    rows[i, R_EN] = math.sqrt(en)
    rows[i, R_DAMPING2] = scal[S_DAMPING2]
    smin = np.inf
    for s in range(self_out.shape[0]):
        smin = min(smin, self_out[s, SELF_D])
    rows[i, R_SELF_MIN] = smin
    rows[i, R_TASK_SCALE] = scal[S_TASK_SCALE]
    rows[i, R_NS_SCALE] = scal[S_NS_SCALE]
    rows[i, R_ORIENT_ERROR] = scal[S_ORIENT_ERROR]
    rows[i, R_QP_STATUS] = scal[S_QP_STATUS]
    rows[i, R_QP_SLACK] = scal[S_QP_SLACK]
    c = R_FIXED
    for j in range(nv):
        rows[i, c + j] = st[ST_V, j]
        rows[i, c + nv + j] = st[ST_Q, j]
        rows[i, c + 2 * nv + j] = vecs[V_TAU, j]
    c += 3 * nv
    dist = c + n_groups
    for k in range(n_groups):
        rows[i, c + k] = np.inf
        for j in range(n_obs):
            rows[i, dist + k * n_obs + j] = np.inf
    for k in range(geo.shape[0]):
        grp = int(geo[k, G_GROUP])
        for j in range(n_obs):
            d = pairs[k, j, PAIR_D]
            if d < rows[i, dist + grp * n_obs + j]:
                rows[i, dist + grp * n_obs + j] = d
            if d < rows[i, c + grp]:
                rows[i, c + grp] = d


@_jit
def plant_step(
    ptrs: npt.NDArray[np.int64],
    prm: FloatArray,
    geo: FloatArray,
    pair_index: FloatArray,
    n_obs: int,
    limits: FloatArray,
    state: FloatArray,
    out: FloatArray,
    rows: FloatArray,
) -> bool:
    """Semi-implicit Euler after ABA (``v += a dt; q += v dt``), position limits, divergence
    check, collision count, recorder row, clock.

    ``limits`` rows: lower and upper position [rad], effort [N·m]. With ``P_CLAMP`` a joint
    past a limit is held at it and its motion into the limit stopped; otherwise it is only
    flagged. Returns True when the step diverged (non-finite state or torque, tip error
    beyond :func:`error_bound`, a joint faster than ``P_MAX_SPEED``); the state, clock,
    counters and recorder are then left as they were.
    """
    st, clock, colliding, vecs, scal, pairs, self_out = _views(prm, geo, pair_index, n_obs, state, out)
    a = numba.carray(_voidptr(ptrs[PT_A]), (int(prm[P_NV]),), np.float64)
    n_groups = int(prm[P_N_GROUPS])
    nv = st.shape[1]
    dt = prm[P_DT]
    clamp = prm[P_CLAMP] > 0.0
    q_new = np.empty(nv)
    v_new = np.empty(nv)
    at_limit = False
    finite = True
    vmax = 0.0
    over = False
    excursion = 0.0
    speed_ratio = 0.0
    torque_ratio = 0.0
    for j in range(nv):
        vj = st[ST_V, j] + a[j] * dt
        qj = st[ST_Q, j] + vj * dt
        lo = qj < limits[0, j]
        hi = qj > limits[1, j]
        if lo or hi:
            at_limit = True
            excursion = max(excursion, limits[0, j] - qj, qj - limits[1, j])
        if clamp:
            if lo:
                qj = limits[0, j]
                vj = max(vj, 0.0)
            elif hi:
                qj = limits[1, j]
                vj = min(vj, 0.0)
        q_new[j] = qj
        v_new[j] = vj
        tj = vecs[V_TAU, j]
        if not (math.isfinite(qj) and math.isfinite(vj) and math.isfinite(tj)):
            finite = False
        av = abs(vj)
        if av > vmax or math.isnan(av):
            vmax = av
        if abs(tj) > limits[2, j]:
            over = True
        speed_ratio = max(speed_ratio, av / limits[3, j])
        torque_ratio = max(torque_ratio, abs(tj) / limits[2, j])
    err = scal[S_ERROR]
    diverged = (not finite) or err > error_bound(prm, scal[S_XD : S_XD + 3]) or vmax > prm[P_MAX_SPEED]
    clock[C_VMAX] = vmax
    clock[C_DIVERGED] = 1.0 if diverged else 0.0
    if diverged:
        return True
    # collisions (pairs that start touching this step) at the state the controller acted on
    new = 0
    n_obs = pairs.shape[1]
    for k in range(pairs.shape[0]):
        for j in range(n_obs):
            c = pairs[k, j, PAIR_D] <= 0.0
            if c and colliding[k * n_obs + j] == 0.0:
                new += 1
            colliding[k * n_obs + j] = 1.0 if c else 0.0
    base = pairs.shape[0] * n_obs
    new_self = 0
    for s in range(self_out.shape[0]):
        c = self_out[s, SELF_D] <= 0.0
        if c and colliding[base + s] == 0.0:
            new_self += 1
        colliding[base + s] = 1.0 if c else 0.0
    steps = int(clock[C_STEPS])
    if steps % int(prm[P_RECORD_EVERY]) == 0:
        count = int(clock[C_REC_COUNT])
        record_row(rows, count % rows.shape[0], clock[C_T], st, vecs, scal, geo, pairs, self_out, n_groups)
        clock[C_REC_COUNT] = count + 1
    step_tau = 0.0
    for j in range(nv):
        step_tau = max(step_tau, abs(vecs[V_TAU, j] - st[ST_TAUPREV, j]))
        st[ST_TAUPREV, j] = vecs[V_TAU, j]
    if steps > 0:
        clock[C_MAX_TORQUE_STEP] = max(clock[C_MAX_TORQUE_STEP], step_tau)
    for j in range(nv):
        st[ST_GPREV, j] = vecs[V_G, j]
        st[ST_Q, j] = q_new[j]
        st[ST_V, j] = v_new[j]
    clock[C_HAS_GPREV] = 1.0
    clock[C_COLLISIONS] += new
    clock[C_SELF_COLLISIONS] += new_self
    clock[C_AT_LIMIT] = 1.0 if at_limit else 0.0
    clock[C_TORQUE_OVER] = 1.0 if over else 0.0
    if at_limit:
        clock[C_LIMIT_STEPS] += 1.0
    if over:
        clock[C_TORQUE_OVER_STEPS] += 1.0
    clock[C_MAX_EXCURSION] = max(clock[C_MAX_EXCURSION], excursion)
    clock[C_MAX_SPEED_RATIO] = max(clock[C_MAX_SPEED_RATIO], speed_ratio)
    clock[C_MAX_TORQUE_RATIO] = max(clock[C_MAX_TORQUE_RATIO], torque_ratio)
    if prm[P_QP] > 0.0:
        count_qp(prm, scal, clock)
    if scal[S_TASK_SCALE] < 1.0:
        clock[C_TASK_SCALED_STEPS] += 1.0
    if scal[S_NS_SCALE] < 1.0 or scal[S_N_SAT] > 0.0:
        clock[C_NS_SCALED_STEPS] += 1.0
    clock[C_STEPS] = steps + 1
    clock[C_T] += dt
    return False
