"""The control-barrier QP of the ``cbf-qp`` method, solved each step with proxsuite.

:func:`robot.kernels.qp_assemble` writes the QP's matrices from the step's pairs (the compiled
half); :class:`BarrierFilter` hands them to proxsuite's dense solver, warm-started from the last
step, and :func:`robot.kernels.qp_apply` turns the solution into the command. The QP itself
is written out in :mod:`robot.kernels.barrier`.
"""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt
import proxsuite

from robot import kernels as K

FloatArray = npt.NDArray[np.float64]

EPS_ABS = 1e-9
"""Absolute tolerance of the solver on the primal and dual residuals."""
EPS_GAP = 1e-7
"""Absolute tolerance on the duality gap (complementary slackness); tighter, a solve whose
residuals are at 1e-11 can still run out of iterations on the gap's rounding."""
PROBE_ITER = 40
"""Warm iterations the hard QP gets while the last step was relaxed."""
MAX_ITER = 300
"""Iterations after which a solve stops: a warm-started one is then redone from scratch, a cold
one counts as failed (the command falls back, see :func:`robot.kernels.qp_apply`)."""
_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
_MAX_ITER = proxsuite.proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED
_NO_EQ = np.zeros(0)


DECIMALS = 12
"""Decimals the solution is rounded to before it is used (as the command and as the next warm
start): far below the solver's tolerance (1e-9), it removes the run-to-run noise of components
near zero (about 1e-27)."""
ALIGN = 64
"""Byte alignment of every array handed to the solver (a cache line, AVX-512's vector width).

proxsuite's solution is not bitwise reproducible: for identical inputs it differed from process
to process by up to 1e-11 (the alignment of the arrays it reads changes the order of its
vectorised sums). Handing it every array at a fixed alignment, the rows column-major (no
conversion copy at a chance address), and rounding its solution (DECIMALS) leaves a noise of
about 1e-11 rad in q over a run, which the scenes' figures do not show (the barrier-qp runs agree
to their printed digits from process to process); a run is not bitwise reproducible."""


def aligned(shape: tuple[int, ...], order: str = "C") -> FloatArray:
    """Zeros of ``shape`` whose first element sits on an ``ALIGN``-byte boundary."""
    size = int(np.prod(shape))
    raw = np.zeros(size + ALIGN // 8)
    start = (-raw.ctypes.data % ALIGN) // 8
    return raw[start : start + size].reshape(shape, order=order)  # type: ignore[call-overload]


class BarrierFilter:
    """One simulation's QP: its buffers and its proxsuite solver.

    Args:
        nv: Joints.
        n_prim, n_obs, n_self: Primitives, obstacles and self pairs (fix the QP's rows).

    Attributes:
        H, g, C, l, u: The last QP: ``min 1/2 x^T H x + g^T x`` s.t. ``l <= C x <= u`` over the
            first ``rows`` rows, ``x = (qdd, s)``, ``s = w sigma``.
        rows: Rows of the last QP: the barriers of the pairs in range, the joint box, the torque
            rows, the slack's sign (a solver per row count, each warm-started from its last use).
        solve_s: Wall time of the last ``update`` + ``solve`` [s] (the QP's share of a step).
        cold_solves: Solves started from scratch (the first, warm starts that got stuck, relaxed ones).
        relaxed_solves: Steps whose hard-barrier QP had no solution (solved with the slack).
    """

    def __init__(self, nv: int, n_prim: int, n_obs: int, n_self: int) -> None:
        n, n_in = K.rows_of(n_prim, n_obs, n_self, nv)
        self.nv = nv
        self.H = aligned((n, n), "F")
        self.g = aligned((n,))
        self.C = aligned((n_in, n))
        self.l = aligned((n_in,))
        self.u = aligned((n_in,))
        self._x0, self._z0 = aligned((n,)), aligned((n_in,))
        self._Cf = aligned((n_in * n,))  # the rows in use, column-major, as the solver reads them
        self.rows = 2 * nv + 1
        self.solve_s = 0.0
        self.cold_solves = 0
        self.relaxed_solves = 0
        self._solvers: dict[tuple[int, bool], proxsuite.proxqp.dense.QP] = {}
        self._qp = self._solver(self.rows, False)
        self._relaxed = False

    def _solver(self, rows: int, relaxed: bool) -> proxsuite.proxqp.dense.QP:
        """The solver for a QP of ``rows`` rows, hard or relaxed (one per kind and size, each
        warm-started from its own last solution)."""
        qp = self._solvers.get((rows, relaxed))
        if qp is None:
            B = proxsuite.proxqp.dense
            qp = B.QP(self.nv + 1, 0, rows, False, B.HessianType.Dense, B.DenseBackend.PrimalDualLDLT)
            settings = qp.settings
            settings.eps_abs = EPS_ABS
            settings.eps_rel = 0.0
            settings.max_iter = MAX_ITER
            settings.verbose = False
            settings.check_duality_gap = True  # complementarity too, not only the primal and dual residuals
            settings.eps_duality_gap_abs = EPS_GAP
            settings.eps_duality_gap_rel = 0.0
            settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
            self._solvers[(rows, relaxed)] = qp
        return qp

    def _solve(self, n: int, relaxed: bool, max_iter: int) -> object:
        """Solve the current QP, warm-started when this kind and size was solved before, else cold."""
        warm = (n, relaxed) in self._solvers
        qp = self._qp = self._solver(n, relaxed)
        if not warm:
            return self._cold_solve(n, relaxed)
        x0, z0 = self._x0, self._z0[:n]  # its last solution, as rounded (see DECIMALS)
        x0[:] = np.round(qp.results.x, DECIMALS)
        z0[:] = np.round(qp.results.z, DECIMALS)
        qp.settings.max_iter = max_iter
        qp.update(H=self.H, g=self.g, C=self._C_in, l=self.l[:n], u=self.u[:n])
        qp.solve(x0, _NO_EQ, z0)
        return qp.results.info.status

    def _cold_solve(self, n: int, relaxed: bool) -> object:
        """Solve the current QP from scratch (no warm start)."""
        qp = self._qp = self._solver(n, relaxed)
        qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        qp.settings.max_iter = MAX_ITER
        qp.init(self.H, self.g, None, None, self._C_in, self.l[:n], self.u[:n])
        qp.solve()
        qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
        self.cold_solves += 1
        return qp.results.info.status

    @property
    def results(self) -> proxsuite.proxqp.Results:
        """The solver's last results: ``x``, the inequality multipliers ``z``, ``info``."""
        return self._qp.results

    def step(
        self,
        ptrs: npt.NDArray[np.int64],
        prm: FloatArray,
        geo: FloatArray,
        pair_index: FloatArray,
        obstacles: FloatArray,
        motion: FloatArray,
        limits: FloatArray,
        state: FloatArray,
        out: FloatArray,
    ) -> None:
        """Assemble, solve and apply one step's QP (after :func:`robot.kernels.control_step`).

        Two stages, each with its own solvers: the barriers hard first (the slack held at 0),
        warm-started; only when that QP has no solution are the barriers relaxed through the
        penalised slack. A warm start that stops short (the active set jumped) is redone from
        scratch before giving up, except while the last step was relaxed too: proving a QP
        infeasible costs the solver hundreds of iterations, so there the hard QP gets
        ``PROBE_ITER`` warm iterations and then the relaxed QP is solved.
        """
        active = K.qp_assemble(
            ptrs, prm, geo, pair_index, obstacles, motion, limits, state, out, self.H, self.g, self.C, self.l, self.u
        )
        t0 = time.perf_counter()
        self.rows = n = int(active) + 2 * self.nv + 1
        Cf = self._Cf[: n * (self.nv + 1)].reshape((n, self.nv + 1), order="F")
        Cf[:] = self.C[:n]
        self._C_in = Cf
        self.u[n - 1] = 0.0  # stage 1: sigma = 0, the barriers hold exactly
        status = self._solve(n, relaxed=False, max_iter=PROBE_ITER if self._relaxed else MAX_ITER)
        if status == _MAX_ITER and not self._relaxed:
            status = self._cold_solve(n, relaxed=False)
        self._relaxed = status != _SOLVED
        if self._relaxed:  # stage 2: no command meets every barrier within the limits
            self.u[n - 1] = np.inf
            status = self._solve(n, relaxed=True, max_iter=MAX_ITER)
            if status == _MAX_ITER:
                status = self._cold_solve(n, relaxed=True)
            self.relaxed_solves += 1
        qp = self._qp
        self.solve_s = time.perf_counter() - t0
        info = qp.results.info
        n_obs = motion.shape[0]
        x = np.round(qp.results.x, DECIMALS)
        K.qp_apply(ptrs, prm, geo, pair_index, n_obs, limits, state, out, x, info.status == _SOLVED, int(info.iter))
