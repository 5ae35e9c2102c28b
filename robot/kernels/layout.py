"""Shared layouts of the compiled step: table columns, buffer slices, the pointer table, the cache."""

from __future__ import annotations

import ctypes
import hashlib
import os
from pathlib import Path

import numba
import numpy as np
import numpy.typing as npt
from numba import types as _nb_types
from numba.core import cgutils as _cgutils
from numba.core import config as _numba_config
from numba.extending import intrinsic as _intrinsic

FloatArray = npt.NDArray[np.float64]


def cache_dir() -> Path:
    """Folder the compiled kernels are cached in (see the module docstring)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    if os.environ.get("LWA4_AVOID_CACHE_DIR"):
        return Path(os.environ["LWA4_AVOID_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "lwa4-avoid" / "numba"


def sources_digest() -> str:
    """Digest of every module of this package. numba invalidates a cached function only when
    its own file changes, not when a function it calls (in another stage module) does; the
    compiled code therefore lives in a sub-folder named by the digest of all of them."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def compiled_dir() -> Path:
    """Where numba writes this version of the kernels: ``cache_dir() / "kernels-<digest>"``."""
    return cache_dir() / f"kernels-{sources_digest()}"


_numba_config.CACHE_DIR = str(compiled_dir())


def _jit(fn):  # type: ignore[no-untyped-def]
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


COINCIDENT_EPS = 1e-12
"""Axis-to-point distance [m] below which the escape direction is undefined and a fixed
perpendicular to the primitive's axis is used instead."""

# ---------------------------------------------------------------------------------------
# Layouts shared with robot.sim (Python side) and the kernels below.
# Primitive table ``geo`` (P, G_N): centre and axis in the joint frame, half-length,
# radius, number of velocity indices that carry it, index of its joint pose, report group.
G_CENTRE, G_AXIS, G_HALF, G_RADIUS, G_NJ, G_POSE, G_GROUP = 0, 3, 6, 7, 8, 9, 10
G_N = 11
# Obstacle table (n_obs, 4): centre, radius.
# Obstacle pair rows (P, n_obs, PAIR_N): d, closest point on the primitive, escape direction.
PAIR_D, PAIR_P, PAIR_U = 0, 1, 4
PAIR_N = 7
# Self pair rows (S, SELF_N): d, closest point on a, on b, direction from b to a.
SELF_D, SELF_PA, SELF_PB, SELF_U = 0, 1, 4, 7
SELF_N = 10
# Objective codes (each objective class declares its own, see robot.objectives).
OBJ_ESCAPE, OBJ_RECIPROCAL, OBJ_MIN, OBJ_SQUARED, OBJ_REFERENCED, OBJ_NONE = 0, 1, 2, 3, 4, 5
# Task codes (each trajectory class declares its own, see robot.trajectory).
TASK_HOLD, TASK_LINE, TASK_TARGET = 0, 1, 2
# Task table (TASK_N,): code, then per task:
#   hold:   point(3)
#   line:   start(3) unit(3) length speed ramp loop t0
#   target: omega max_acc goal(3) | state x(3) xd(3) xdd(3)
TASK_CODE = 0
TASK_PRM = 1
TASK_STATE = 7
TASK_N = 16
# Parameter vector ``prm`` (Python writes it when the parameters change).
(
    P_KP,
    P_KV,
    P_KN,
    P_DAMPING,
    P_SIGMA,
    P_DT,
    P_OBJ,
    P_OBJ_A,
    P_OBJ_B,
    P_OBJ_C,
    P_BACKWARD,
    P_CLAMP,
    P_MAX_SPEED,
    P_MAX_ERROR,
    P_REACH,
    P_REACH_CENTRE,
) = range(16)
P_TOOL_LOCAL = 18  # tool point in its joint's frame (3)
P_TOOL_POSE = 21
P_TOOL_NJ = 22
P_M = 23  # number of controlled task rows
P_RECORD_EVERY = 27
P_NV = 28
P_N_GROUPS = 29
P_LIMITS = 30  # 1: the arm's limits in the controller (robot.kernels.limits)
P_LIMIT_MARGIN = 31  # margin inside the position limits [rad]
P_A_MAX = 32  # joint acceleration bound of the limits [rad/s^2]
P_TORQUE_SAT = 33  # 1: the plant saturates torques at the effort limits
P_ORIENT = 34  # orientation task: ORIENT_NONE, ORIENT_LEVEL or ORIENT_POSE
P_TOOL_ROT = 35  # tool frame's rotation in its joint's frame, row-major (9)
P_TOOL_DIR = 44  # the tool direction held (tool frame) for ORIENT_LEVEL (3)
P_DIR_D = 47  # the world direction it is held along (3)
P_ROT_D = 50  # the tool's desired world rotation for ORIENT_POSE, row-major (9)
P_AXES = 59  # the task rows (up to 6): 0-2 position x, y, z; 3-5 rotation about world x, y, z
P_SELF_INFLUENCE = 65  # distance within which a self-collision pair pushes [m]
# The control-barrier QP (robot.kernels.barrier): on/off, k1 [1/s], k2 [1/s^2], d_safe [m],
# influence distance [m], slack penalty [N·m·s^2/m], task weight [kg].
P_QP, P_CBF_K1, P_CBF_K2, P_CBF_D_SAFE, P_CBF_INFLUENCE, P_CBF_SLACK_WEIGHT = 66, 67, 68, 69, 70, 71
P_CBF_TASK_WEIGHT = 72  # weight of the task acceleration error in the QP's cost [kg]
P_N = 73
ORIENT_NONE, ORIENT_LEVEL, ORIENT_POSE = 0, 1, 2
# Pointer table ``ptrs`` (int64): addresses of the arrays Pinocchio fills in its own Data
# (Eigen, column-major), read in place without a Python-to-C++ copy: the world-frame joint
# twists J (6, nv) and their variation dJ, the mass matrix M (upper triangle), the bias N
# (gravity or nonlinear effects), the ABA acceleration, then each joint pose in use:
# rotation (3, 3) and translation (3,).
PT_J, PT_DJ, PT_M, PT_N, PT_A, PT_POSES = range(6)


def pointer_table(data: object, pose_joints: tuple[int, ...], bias: str = "gravity") -> npt.NDArray[np.int64]:
    """Addresses of ``data.J, data.dJ, data.M``, the bias (``data.g`` for "gravity", ``data.nle``
    for "full"), ``data.ddq`` and the poses ``data.oMi[j]`` of ``pose_joints``.

    The addresses stay valid as long as ``data`` lives (Pinocchio never reallocates them); the
    caller keeps ``data`` alive beside the table.
    """
    d = data
    arrays = [d.J, d.dJ, d.M, d.g if bias == "gravity" else d.nle, d.ddq]  # type: ignore[attr-defined]
    for j in pose_joints:
        arrays += [d.oMi[j].rotation, d.oMi[j].translation]  # type: ignore[attr-defined]
    for arr in arrays[:3]:
        assert arr.flags.f_contiguous, "Pinocchio's matrices are column-major"
    return np.array([arr.ctypes.data for arr in arrays], dtype=np.int64)


# Clock / counters ``clock`` (state scalars the plant advances).
C_T, C_STEPS, C_COLLISIONS, C_HAS_GPREV, C_REC_COUNT, C_AT_LIMIT, C_TORQUE_OVER, C_VMAX, C_DIVERGED = range(9)
# Run counters for the summaries (since the last reset):
(
    C_LIMIT_STEPS,  # steps with a joint at or past a position limit
    C_MAX_EXCURSION,  # largest distance past a position limit [rad]
    C_MAX_SPEED_RATIO,  # largest |v_j| / speed limit
    C_MAX_TORQUE_RATIO,  # largest |tau_j| / effort limit
    C_TASK_SCALED_STEPS,  # steps whose task acceleration was scaled down by the limits
    C_NS_SCALED_STEPS,  # steps whose null-space motion was saturated or scaled by the limits
    C_SELF_COLLISIONS,  # self-collision pairs that started touching
    C_TORQUE_OVER_STEPS,  # steps with a torque past its effort limit
    C_MAX_TORQUE_STEP,  # largest one-step change of a joint torque, the first step from rest not counted [N·m]
    C_QP_SLACK_STEPS,  # steps the QP relaxed its barriers through the slack
    C_QP_FAILED_STEPS,  # steps the QP solver did not solve (the command fell back to the clipped Eq. 11)
    C_QP_MAX_SLACK,  # largest slack [m/s^2]
    C_QP_MIN_CLEARANCE,  # smallest pair distance on steps solved without slack [m]
    C_QP_MAX_VIOLATION,  # largest d_safe - d on steps solved without slack (<= 0 when clear) [m]
) = range(9, 23)
C_N = 23
# Joint vectors ``vecs`` (V_N, nv) written by the control step.
V_G, V_EN, V_QDD, V_TAU, V_E = range(5)
V_N = 5
# Scalars ``scal`` written by the control step.
S_DAMPING2, S_SIGMA_MIN, S_ERROR, S_X, S_XD, S_XD_D, S_XDD_D = 0, 1, 2, 3, 6, 9, 12
S_TASK_SCALE, S_NS_SCALE, S_N_SAT = 15, 16, 17  # limits: task scale, null-space scale, saturated joints
S_ORIENT_ERROR = 18  # orientation error [rad] (angle to the held direction or pose)
S_ORIENT_E = 19  # orientation error vector, world frame (3) [rad]
# QP: status (QP_* code), slack [m/s^2], barrier rows in range, solver iterations.
# S_QP_MIN_D: smallest distance of a pair the QP can move; S_QP_SHORTFALL: its largest d_safe - d.
S_QP_STATUS, S_QP_SLACK, S_QP_ROWS, S_QP_ITER, S_QP_MIN_D, S_QP_SHORTFALL = 22, 23, 24, 25, 26, 27
S_N = 28
QP_OFF, QP_SOLVED, QP_SLACKED, QP_FAILED = 0, 1, 2, 3
SELF_D_SAFE_FRACTION = 0.2
"""The QP's safe distance of a self pair as a fraction of its influence distance (the obstacles'
d_safe is sized for a person, far more than two links of one arm need)."""
# State rows ``st`` (ST_N, nv): q, v, g and tau of the previous step.
ST_Q, ST_V, ST_GPREV, ST_TAUPREV = 0, 1, 2, 3
ST_N = 4
# Recorder columns: fixed scalars first, then blocks whose size depends on the model.
R_T, R_X, R_XD, R_ERROR, R_EN, R_DAMPING2, R_SELF_MIN, R_TASK_SCALE, R_NS_SCALE = 0, 1, 4, 7, 8, 9, 10, 11, 12
R_ORIENT_ERROR = 13
R_QP_STATUS, R_QP_SLACK = 14, 15
R_FIXED = 16


def state_layout(nv: int, n_pairs: int) -> dict[str, slice]:
    """Slices of the flat state buffer: q, v, g of the previous step, the clock, the pair flags."""
    c = ST_N * nv
    return {
        "st": slice(0, c),
        "clock": slice(c, c + C_N),
        "colliding": slice(c + C_N, c + C_N + n_pairs),
    }


def output_layout(nv: int, n_prim: int, n_obs: int, n_self: int) -> dict[str, slice]:
    """Slices of one flat output buffer: joint vectors, scalars, obstacle pairs, self pairs."""
    a = V_N * nv
    b = a + S_N
    c = b + n_prim * n_obs * PAIR_N
    return {"vecs": slice(0, a), "scal": slice(a, b), "pairs": slice(b, c), "self": slice(c, c + n_self * SELF_N)}


if _numba_config.DISABLE_JIT:  # plain Python: numba.carray takes a ctypes pointer

    def _voidptr(address: int) -> ctypes.c_void_p:
        return ctypes.c_void_p(int(address))

else:

    @_intrinsic
    def _voidptr(typingctx, address):  # type: ignore[no-untyped-def]
        """The integer ``address`` as a ``void*`` (for ``numba.carray`` / ``numba.farray``)."""

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            return builder.inttoptr(args[0], _cgutils.voidptr_t)

        return _nb_types.voidptr(address), codegen


def record_layout(nv: int, n_groups: int, n_obs: int) -> dict[str, slice]:
    """Column slices of every recorded field in a recorder row (as :func:`record_row` writes)."""
    c = R_FIXED
    out = {
        "t": slice(R_T, R_T + 1),
        "x": slice(R_X, R_X + 3),
        "x_d": slice(R_XD, R_XD + 3),
        "error": slice(R_ERROR, R_ERROR + 1),
        "e_N_norm": slice(R_EN, R_EN + 1),
        "damping2": slice(R_DAMPING2, R_DAMPING2 + 1),
        "self_min": slice(R_SELF_MIN, R_SELF_MIN + 1),
        "task_scale": slice(R_TASK_SCALE, R_TASK_SCALE + 1),
        "ns_scale": slice(R_NS_SCALE, R_NS_SCALE + 1),
        "orientation_error": slice(R_ORIENT_ERROR, R_ORIENT_ERROR + 1),
        "qp_status": slice(R_QP_STATUS, R_QP_STATUS + 1),
        "qp_slack": slice(R_QP_SLACK, R_QP_SLACK + 1),
    }
    for name, n in (("v", nv), ("q", nv), ("tau", nv), ("link_min", n_groups), ("distance", n_groups * n_obs)):
        out[name] = slice(c, c + n)
        c += n
    return out


@_jit
def _views(
    prm: FloatArray, geo: FloatArray, pair_index: FloatArray, n_obs: int, state: FloatArray, out: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Named views of the flat state and output buffers (see :func:`state_layout`, :func:`output_layout`)."""
    nv = int(prm[P_NV])
    n_prim, n_self = geo.shape[0], pair_index.shape[0]
    c = ST_N * nv
    st = state[:c].reshape((ST_N, nv))
    clock = state[c : c + C_N]
    colliding = state[c + C_N : c + C_N + n_prim * n_obs + n_self]
    a = V_N * nv
    b = a + S_N
    e = b + n_prim * n_obs * PAIR_N
    vecs = out[:a].reshape((V_N, nv))
    scal = out[a:b]
    pairs = out[b:e].reshape((n_prim, n_obs, PAIR_N))
    self_out = out[e : e + n_self * SELF_N].reshape((n_self, SELF_N))
    return st, clock, colliding, vecs, scal, pairs, self_out
