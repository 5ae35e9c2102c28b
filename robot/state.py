"""The state a simulation hands to the compiled step, its outputs, the recorder and snapshots.

:class:`SimState` and :class:`StepOutputs` are flat buffers with named views, laid out as
:func:`robot.kernels.state_layout` and :func:`robot.kernels.output_layout` say; the kernels
read and write the buffers, Python reads the views. :class:`Recorder` is the preallocated ring
of recorded rows; :class:`Snapshot` a copied view of one step for another thread.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from robot import kernels as K

FloatArray = npt.NDArray[np.float64]


class Recorder:
    """Preallocated ring buffer of everything the paper plots, one row per recorded step.

    One ``(capacity, width)`` array written by :func:`robot.kernels.record_row`; the columns
    of each field are given by :func:`robot.kernels.record_layout`. ``rec.<field>`` is the raw
    ring (``(capacity,)`` or ``(capacity, n)``, ``distance`` as ``(capacity, n_links, n_obs)``);
    :meth:`view` returns the recorded rows of a field in time order.
    """

    FIELDS = (
        "t", "x", "x_d", "error", "e_N_norm", "damping2", "self_min", "task_scale", "ns_scale", "orientation_error",
        "qp_status", "qp_slack", "v", "q", "tau", "link_min", "distance",
    )  # fmt: skip

    def __init__(self, capacity: int, nv: int, n_links: int, n_obs: int, clock: FloatArray) -> None:
        self.capacity = int(capacity)
        self._nv, self._n_links = nv, n_links
        self._clock = clock
        self._allocate(n_obs)

    def _allocate(self, n_obs: int) -> None:
        self.n_obs = n_obs
        self.layout = K.record_layout(self._nv, self._n_links, n_obs)
        width = max(s.stop for s in self.layout.values())
        self.rows = np.full((self.capacity, width), np.nan)

    def use_clock(self, clock: FloatArray) -> None:
        """Count rows in ``clock[kernels.C_REC_COUNT]`` (the simulation's state, which the plant
        step advances); called when the simulation replaces its state buffer."""
        self._clock = clock

    @property
    def count(self) -> int:
        """Rows written in total (may exceed the capacity)."""
        return int(self._clock[K.C_REC_COUNT])

    @count.setter
    def count(self, n: int) -> None:
        self._clock[K.C_REC_COUNT] = n

    def resize_obstacles(self, n_obs: int) -> None:
        """Obstacle count changed: pair distances restart (every other column is kept)."""
        old, old_layout = self.rows, self.layout
        self._allocate(n_obs)
        for name, sl in old_layout.items():
            if name != "distance":
                self.rows[:, self.layout[name]] = old[:, sl]

    def __getattr__(self, name: str) -> FloatArray:
        if name not in Recorder.FIELDS or "layout" not in self.__dict__:
            raise AttributeError(name)
        arr = self.rows[:, self.layout[name]]
        if name == "distance":
            return arr.reshape(self.capacity, self._n_links, self.n_obs)
        if arr.shape[1] == 1 and name not in ("v", "q", "tau", "link_min"):
            return arr[:, 0]
        return arr

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    @property
    def nbytes(self) -> int:
        """Memory held by the preallocated rows [bytes] (fixed: it never grows)."""
        return int(self.rows.nbytes)

    def view(self, name: str) -> FloatArray:
        """Recorded rows of one field in time order (a copy)."""
        arr = getattr(self, name)
        n = len(self)
        if self.count <= self.capacity:
            return arr[:n].copy()
        i = self.count % self.capacity
        return np.concatenate([arr[i:], arr[:i]])


@dataclass
class Snapshot:
    """A copied view of one step, safe to hand to another thread.

    Distances are per link (report group) and obstacle: the closest primitive of the link.
    """

    t: float
    q: FloatArray
    v: FloatArray
    x: FloatArray
    x_d: FloatArray
    error: float
    e_N_norm: float
    tau: FloatArray
    g: FloatArray
    d: FloatArray
    p_link: FloatArray
    u: FloatArray
    obstacle_centres: FloatArray
    damping2: float
    sigma_min: float
    collisions: int
    in_collision: bool
    torque_over_limit: bool
    at_joint_limit: bool
    step_s: float
    steps: int
    task_scale: float = 1.0
    """Scale the limits applied to the task acceleration (1: none; robot.kernels.limits)."""
    saturated_joints: int = 0
    """Joints the limits held at the edge of their acceleration box this step."""
    self_collisions: int = 0
    """Self-collision pairs that started touching since the last reset."""
    self_d: FloatArray = field(default_factory=lambda: np.zeros(0))
    """Distance of every self-collision pair ``(S,)`` [m]."""
    self_points: FloatArray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    """Closest points of every self-collision pair on its two primitives ``(S, 2, 3)`` [m]."""
    qp_status: str = "off"
    """The barrier QP's last step: "off" (another method), "solved", "slack" (relaxed), "failed"."""
    qp_slack: float = 0.0
    """The QP's slack [m/s^2] (NaN when it failed)."""
    qp_rows: int = 0
    """Barrier rows in range at the last step."""


class StepOutputs:
    """One set of the buffers the compiled step writes: a flat array and named views into it
    (see :func:`robot.kernels.output_layout`). Two sets alternate, see :class:`SimState`."""

    def __init__(self, nv: int, n_prim: int, n_obs: int, n_self: int) -> None:
        lay = K.output_layout(nv, n_prim, n_obs, n_self)
        self.buf = np.zeros(lay["self"].stop)
        self.vecs = self.buf[lay["vecs"]].reshape(K.V_N, nv)
        self.scal = self.buf[lay["scal"]]
        self.pairs = self.buf[lay["pairs"]].reshape(n_prim, n_obs, K.PAIR_N)
        self.self_out = self.buf[lay["self"]].reshape(n_self, K.SELF_N)
        self.clear()

    def clear(self) -> None:
        self.buf[:] = 0.0
        self.scal[K.S_SIGMA_MIN] = np.nan

    @property
    def tau(self) -> FloatArray:
        return self.vecs[K.V_TAU]


class SimState:
    """Everything that changes from step to step, in one flat buffer the kernels read and write
    (see :func:`robot.kernels.state_layout`), with named views.

    Attributes:
        buf: The buffer.
        st: ``(4, nv)`` view: rows q [rad], v [rad/s], g [rad/s] and tau [N·m] of the previous step.
        clock: ``(kernels.C_N,)`` view: time [s], step count, collision count, flags.
        colliding: ``(P * n_obs + S,)`` view: 1 where a pair touched at the last step.
        outputs: Two sets of step outputs; ``outputs[cur]`` holds the last step's.
        cur: Index of the last step's outputs.
        step_s: Wall time of the last step [s].
    """

    def __init__(self, nv: int, n_pairs: int, outputs: tuple[StepOutputs, StepOutputs]) -> None:
        lay = K.state_layout(nv, n_pairs)
        self.buf = np.zeros(lay["colliding"].stop)
        self.st = self.buf[lay["st"]].reshape(K.ST_N, nv)
        self.clock = self.buf[lay["clock"]]
        self.colliding = self.buf[lay["colliding"]]
        self.outputs = outputs
        self.cur = 0
        self.step_s = 0.0

    def resized(self, n_pairs: int, outputs: tuple[StepOutputs, StepOutputs]) -> SimState:
        """The same state with room for ``n_pairs`` pair flags (cleared) and new outputs."""
        new = SimState(self.st.shape[1], n_pairs, outputs)
        new.st[:] = self.st
        new.clock[:] = self.clock
        new.step_s = self.step_s
        return new

    @property
    def last(self) -> StepOutputs:
        return self.outputs[self.cur]
