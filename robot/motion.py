"""Obstacles that move: scripted motions, and a smoothing follower for updated positions.

The compiled step reads obstacle *positions* only and takes gdot of Eq. (13) as g's backward
difference over one step, so a position that jumps by ``D`` reaches Eq. (13) as ``D / dt``
for one step: a 7 mm jump at 1 kHz is a torque spike of about 25 N·m on joint 1 in the
section 6.2 scene. Here: scripted motions of one obstacle (:class:`Static`, :class:`Step`,
:class:`ConstantApproach`, :class:`Sinusoid`; closed-form positions and velocities, and
:func:`obstacles_at`); :class:`PositionFilter`, a critically damped follower of updated
target positions (a drag at ~30 Hz, a sensor) advanced at the simulation rate with an
acceleration bound, its velocity its own state (the server runs one per obstacle); and
:class:`ObstacleMotion` / :class:`ScriptedObstacles`, a scripted scene for a batch run, raw
or through the follower.

The follower's lag, from its closed form (:class:`Smoothing`): a small step ``D`` is followed
as ``D (1 - (1 + w t) exp(-w t))``, 90 % of it after ``t90 = 3.890 / w`` (130 ms at the
default ``w = 30`` rad/s), never overshooting; a target moving at constant speed is followed
``2 / w`` behind (67 ms). The acceleration bound acts through a rate limit of
``e max_acc / (2 w)`` (2.3 m/s by default): a large jump travels at that speed, then settles.
Pure: no I/O, no threads; the stateful classes are owned by one thread (the simulation's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from robot.errors import InvalidParameter, check_point, check_range
from robot.obstacles import Obstacles

FloatArray = npt.NDArray[np.float64]

DEFAULT_BANDWIDTH = 30.0
"""Bandwidth w of the follower [rad/s] (ours): 90 % of a small step in 130 ms, torque changes
per step far below 2 N·m (``docs/RESULTS.md``, "Moving obstacles")."""
DEFAULT_MAX_ACC = 50.0
"""Acceleration bound of the follower [m/s^2] (ours, about 5 g): its speed is then at most
e * 50 / (2 * 30) = 2.3 m/s, faster than a hand; a far jump (typed in the panel) travels so."""
MAX_BANDWIDTH, MAX_ACC = 1000.0, 1000.0
"""Largest bandwidth [rad/s] (w dt = 1 at 1 kHz) and acceleration bound [m/s^2] accepted."""
MAX_SPEED, MAX_FREQUENCY, MAX_TIME = 100.0, 100.0, 1e7
"""Largest scripted speed [m/s] (what :class:`robot.sim.Obstacles` accepts), sinusoid
frequency [Hz] and absolute start time [s]."""
SETTLE_POSITION, SETTLE_SPEED = 1e-9, 1e-8
"""A filtered point closer to its target [m] and slower [m/s] than these is set onto it, at rest."""
RISE_FRACTION = 0.9
"""Fraction of a step that defines the follower's rise time (:meth:`Smoothing.rise_time`)."""


def critically_damped_step(s: float) -> float:
    """Step response of the linear follower at dimensionless time ``s = w t``: ``1 - (1 + s) e^-s``."""
    return 1.0 - (1.0 + s) * math.exp(-s) if s > 0.0 else 0.0


def critically_damped_ramp(s: float) -> float:
    """Ramp response of the linear follower at ``s = w t``, in units of ``1 / w``: ``s - 2 + (s + 2) e^-s``."""
    return s - 2.0 + (s + 2.0) * math.exp(-s) if s > 0.0 else 0.0


def critically_damped_time(fraction: float) -> float:
    """Dimensionless time ``s = w t`` at which the linear step response reaches ``fraction`` of the step.

    Solves ``(1 + s) exp(-s) = 1 - fraction`` by Newton's method (the response is monotonic).

    Raises:
        InvalidParameter: ``fraction`` not in (0, 1).
    """
    p = check_range("fraction", fraction, 0.0, 1.0, lo_open=True)
    if p >= 1.0:
        raise InvalidParameter("fraction must be below 1: the follower reaches the whole step only as t -> inf")
    s = max(1.0, -math.log(1.0 - p) + 1.0)
    for _ in range(100):
        ds = (critically_damped_step(s) - p) / (s * math.exp(-s))  # d/ds of the response: s e^-s
        s = max(s - ds, 1e-12)
        if abs(ds) < 1e-14 * s:
            break
    return s


@dataclass(frozen=True)
class Smoothing:
    """Parameters of the follower of :class:`PositionFilter`.

    A rate limiter moves a virtual target r toward the latest update at ``max_speed``; the
    position follows r through ``xdd = w^2 (r - x) - 2 w xd`` (transfer ``w^2 / (s + w)^2``,
    impulse response ``h(t) = w^2 t e^(-w t) >= 0``). Hence, whatever the updates:

    * ``|xd| <= max_speed`` and ``|xdd| <= max_speed * integral |h'| = 2 w max_speed / e``,
      which is ``max_acc`` (the speed bound is derived from the acceleration bound);
    * the response to one step is monotonic: no overshoot;
    * a step of ``D`` with ``D w^2`` well below ``max_acc`` responds as the linear closed form
      ``D (1 - (1 + w t) e^(-w t))``, 90 % after ``3.890 / w``; larger steps are rate limited
      (:meth:`response` is the exact closed form of both).
    """

    bandwidth: float = DEFAULT_BANDWIDTH
    """Natural frequency w of the follower [rad/s] (both poles at -w)."""
    max_acc: float = DEFAULT_MAX_ACC
    """Bound on the norm of each filtered position's acceleration [m/s^2]."""

    def __post_init__(self) -> None:
        check_range("bandwidth", self.bandwidth, 0.0, MAX_BANDWIDTH, lo_open=True, unit="rad/s")
        check_range("max_acc", self.max_acc, 0.0, MAX_ACC, lo_open=True, unit="m/s^2")

    @property
    def max_speed(self) -> float:
        """Speed bound of the rate limiter, ``e max_acc / (2 w)`` [m/s]."""
        return math.e * self.max_acc / (2.0 * self.bandwidth)

    @property
    def ramp_lag(self) -> float:
        """Steady lag behind a target moving at a constant speed below ``max_speed`` [s]: ``2 / w``."""
        return 2.0 / self.bandwidth

    def response(self, distance: float, t: float) -> tuple[float, float]:
        """Distance covered [m] and speed [m/s] ``t`` [s] after a step of ``distance`` [m], from rest.

        The virtual target ramps at ``max_speed`` for ``T = distance / max_speed``, so the
        response is the difference of two ramp responses: ``v_max (R(t) - R(t - T))`` with
        ``R(t) = t - 2/w + (t + 2/w) e^(-w t)``; its speed is ``v_max (S(t) - S(t - T))`` with
        ``S`` the step response. As ``T -> 0`` this is ``distance`` times the step response.
        """
        d = abs(float(distance))
        if t <= 0.0 or d == 0.0:
            return 0.0, 0.0
        w, vmax = self.bandwidth, self.max_speed
        T = d / vmax
        if w * T < 1e-9:  # a step far below the bound: the linear closed form (no 0/0)
            return d * critically_damped_step(w * t), d * w * w * t * math.exp(-w * t)
        x = vmax * (critically_damped_ramp(w * t) - critically_damped_ramp(w * (t - T))) / w
        v = vmax * (critically_damped_step(w * t) - critically_damped_step(w * (t - T)))
        return x, v

    def rise_time(self, distance: float = 0.0) -> float:
        """Time to 90 % of a step of ``distance`` [m] [s]: ``3.890 / w`` for a small step, more when rate limited."""
        t_lin = critically_damped_time(RISE_FRACTION) / self.bandwidth
        d = abs(float(distance))
        if d == 0.0:
            return t_lin
        lo, hi = 0.0, t_lin + d / self.max_speed  # the ramp then the linear lag bound it
        for _ in range(200):  # bisection on the monotonic response
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.response(d, mid)[0] < RISE_FRACTION * d else (lo, mid)
        return hi

    def peak_speed(self, distance: float) -> float:
        """Bound on the speed of the response to a step of ``distance`` [m] [m/s]: ``min(w D / e, max_speed)``."""
        return min(self.bandwidth * abs(distance) / math.e, self.max_speed)


class Motion(Protocol):
    """How one obstacle centre moves: position and velocity at time t."""

    def position(self, t: float) -> FloatArray:
        """Centre at ``t`` [s], ``(3,)`` [m]."""
        ...

    def velocity(self, t: float) -> FloatArray:
        """Velocity at ``t`` [s], ``(3,)`` [m/s]."""
        ...


@dataclass(frozen=True)
class Static:
    """An obstacle that stays where it is."""

    point: tuple[float, float, float]
    """Centre [m]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", check_point("point", self.point))

    def position(self, t: float) -> FloatArray:
        return np.array(self.point)

    def velocity(self, t: float) -> FloatArray:
        return np.zeros(3)


@dataclass(frozen=True)
class Step:
    """A displacement applied at ``t0``: at once, or as the follower responds to it.

    Without ``smoothing`` the centre jumps at ``t0`` (``position(t0)`` is already displaced)
    and the velocity is reported as 0 (it is unbounded at the jump itself). With
    ``smoothing`` the centre is the closed form :meth:`Smoothing.response` of the follower to
    the jump, ``tau = t - t0`` after it, with its velocity: what a :class:`PositionFilter`
    given the jump at ``t0`` produces step by step.
    """

    start: tuple[float, float, float]
    """Centre before the step [m]."""
    displacement: tuple[float, float, float]
    """Displacement D [m]."""
    t0: float = 0.0
    """Time of the step [s]."""
    smoothing: Smoothing | None = None
    """Follower the displacement goes through; ``None``: a jump."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", check_point("start", self.start))
        object.__setattr__(self, "displacement", check_point("displacement", self.displacement, 10.0))
        check_range("t0", self.t0, -MAX_TIME, MAX_TIME, unit="s")
        if self.smoothing is not None and not isinstance(self.smoothing, Smoothing):
            raise InvalidParameter(f"smoothing must be a Smoothing or None, got {self.smoothing!r}")

    def _unit(self) -> tuple[float, FloatArray]:
        d = np.array(self.displacement)
        n = float(np.linalg.norm(d))
        return n, (d / n if n > 0.0 else d)

    def position(self, t: float) -> FloatArray:
        start = np.array(self.start)
        if self.smoothing is None:
            return start + np.array(self.displacement) if t >= self.t0 else start
        n, u = self._unit()
        return start + self.smoothing.response(n, t - self.t0)[0] * u

    def velocity(self, t: float) -> FloatArray:
        if self.smoothing is None:
            return np.zeros(3)
        n, u = self._unit()
        return self.smoothing.response(n, t - self.t0)[1] * u


@dataclass(frozen=True)
class ConstantApproach:
    """Constant velocity from ``start`` toward ``end``, starting at ``t0``.

    At rest at ``start`` before ``t0``; then ``start + speed (t - t0) u``, ``u`` the unit
    vector toward ``end``; with ``stop`` it stays at ``end`` once there, else it goes on past.
    """

    start: tuple[float, float, float]
    """Centre until ``t0`` [m]."""
    end: tuple[float, float, float]
    """Point it moves toward [m]; sets the direction."""
    speed: float
    """Speed [m/s]."""
    t0: float = 0.0
    """Time the motion starts [s]."""
    stop: bool = True
    """Stop at ``end`` (else continue along the same line)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", check_point("start", self.start))
        object.__setattr__(self, "end", check_point("end", self.end))
        check_range("speed", self.speed, 0.0, MAX_SPEED, unit="m/s")
        check_range("t0", self.t0, -MAX_TIME, MAX_TIME, unit="s")
        if self.distance < 1e-9:
            raise InvalidParameter(f"end must differ from start, got {self.end} for both")

    @property
    def distance(self) -> float:
        """Distance from ``start`` to ``end`` [m]."""
        return float(np.linalg.norm(np.subtract(self.end, self.start)))

    @property
    def direction(self) -> FloatArray:
        """Unit vector from ``start`` toward ``end``."""
        return np.subtract(self.end, self.start) / self.distance

    @property
    def t_end(self) -> float:
        """Time it reaches ``end`` [s] (inf at zero speed)."""
        return self.t0 + self.distance / self.speed if self.speed > 0.0 else math.inf

    def _travelled(self, t: float) -> float:
        s = self.speed * max(t - self.t0, 0.0)
        return min(s, self.distance) if self.stop else s

    def position(self, t: float) -> FloatArray:
        return np.array(self.start) + self._travelled(t) * self.direction

    def velocity(self, t: float) -> FloatArray:
        moving = t >= self.t0 and (not self.stop or t < self.t_end)
        return self.speed * self.direction if moving else np.zeros(3)


@dataclass(frozen=True)
class Sinusoid:
    """``centre + amplitude sin(2 pi f t + phase)``, per axis."""

    centre: tuple[float, float, float]
    """Mean position [m]."""
    amplitude: tuple[float, float, float]
    """Amplitude per axis [m]."""
    frequency: float
    """Frequency f [Hz]."""
    phase: float = 0.0
    """Phase at t = 0 [rad]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", check_point("centre", self.centre))
        object.__setattr__(self, "amplitude", check_point("amplitude", self.amplitude, 10.0))
        check_range("frequency", self.frequency, 0.0, MAX_FREQUENCY, unit="Hz")
        check_range("phase", self.phase, -100.0, 100.0, unit="rad")
        peak = 2.0 * math.pi * self.frequency * float(np.abs(self.amplitude).max())
        if peak > MAX_SPEED:
            raise InvalidParameter(f"a sinusoid peaking at {peak:g} m/s is faster than {MAX_SPEED:g} m/s")

    def position(self, t: float) -> FloatArray:
        arg = 2.0 * math.pi * self.frequency * t + self.phase
        return np.array(self.centre) + np.array(self.amplitude) * math.sin(arg)

    def velocity(self, t: float) -> FloatArray:
        omega = 2.0 * math.pi * self.frequency
        return np.array(self.amplitude) * omega * math.cos(omega * t + self.phase)


def _check_motions(motions: Sequence[Motion]) -> tuple[Motion, ...]:
    for m in motions:
        if not (callable(getattr(m, "position", None)) and callable(getattr(m, "velocity", None))):
            raise InvalidParameter(f"a motion needs position(t) and velocity(t), got {m!r}")
    return tuple(motions)


def obstacles_at(motions: Sequence[Motion], radii: Sequence[float] | None, t: float) -> Obstacles:
    """The obstacles of ``motions`` at time ``t`` [s]: centres, radii [m], velocities [m/s],
    accelerations [m/s^2] (central differences of the velocities over ``ACCELERATION_STEP``).

    Raises:
        InvalidParameter: a motion without ``position``/``velocity``, radii of another count, or
            values :meth:`robot.obstacles.Obstacles.of` refuses."""
    ms = _check_motions(motions)
    if not ms:
        return Obstacles.of(np.zeros((0, 3)))
    c = np.array([m.position(t) for m in ms])
    w = np.array([m.velocity(t) for m in ms])
    h = ACCELERATION_STEP  # a velocity jump shows as the acceleration that reaches it in one 1 ms step
    a = (np.array([m.velocity(t + h) for m in ms]) - np.array([m.velocity(t - h) for m in ms])) / (2.0 * h)
    return Obstacles.of(c, None if radii is None else list(radii), w, a)


ACCELERATION_STEP = 5e-4  # half-width of the central difference of a scripted acceleration [s]


class PositionFilter:
    """Followers of ``n`` target points, advanced at the simulation rate (:class:`Smoothing`).

    State per point: the position ``x``, its velocity ``v`` (the filter's own estimate, no
    differencing) and the rate-limited virtual target ``r``. Each :meth:`advance` solves the
    follower exactly over the step (the virtual target moves at constant velocity, then, if
    it arrives within the step, stays), so the sampled positions are the closed form
    :meth:`Smoothing.response` and the bounds on speed and acceleration hold between samples too.

    Args:
        x0: Initial positions ``(n, 3)`` [m]; also the initial targets (at rest).
        smoothing: Bandwidth and acceleration bound.
    """

    def __init__(self, x0: object, smoothing: Smoothing | None = None) -> None:
        self.smoothing = Smoothing() if smoothing is None else smoothing
        if not isinstance(self.smoothing, Smoothing):
            raise InvalidParameter(f"smoothing must be a Smoothing, got {smoothing!r}")
        self.reset(x0)

    @staticmethod
    def _points(name: str, value: object) -> FloatArray:
        try:
            p = np.array(value, dtype=float).reshape(-1, 3)
        except (TypeError, ValueError):
            p = np.array([np.nan])
        if not np.isfinite(p).all():
            raise InvalidParameter(f"{name} must be (n, 3) finite positions [m], got {value!r}")
        return p

    def reset(self, x: object) -> None:
        """Put every point at ``x`` ``(n, 3)`` [m], at rest, its target there too."""
        self.x = self._points("positions", x).copy()
        self.v = np.zeros_like(self.x)
        self.r = self.x.copy()
        self.target = self.x.copy()
        self._moving = False
        self._ramping = False

    def set_target(self, target: object) -> None:
        """New targets ``(n, 3)`` [m] (same count); the points move to them as the filter advances."""
        p = self._points("targets", target)
        if p.shape != self.x.shape:
            raise InvalidParameter(f"got {len(p)} targets for {len(self.x)} filtered points")
        if not np.array_equal(p, self.target):
            self.target = p.copy()
            self._moving = self._ramping = True

    @property
    def moving(self) -> bool:
        """Whether any point is away from its target or still moving."""
        return self._moving

    def _follow(self, u: FloatArray | None, h: FloatArray | float) -> None:
        """Exact solution over ``h`` [s] (``(n, 1)`` or a scalar) with the virtual target moving
        at ``u`` ``(n, 3)`` [m/s] (``None``: at rest).

        With ``z = x - r(t)``: ``z'' = -w^2 z - 2 w z' - 2 w u``, whose particular solution is
        ``-2 u / w``; the rest decays as ``(z0 + c t) e^(-w t)``, ``c = z0' + w z0``.
        """
        w = self.smoothing.bandwidth
        E = np.exp(-w * h)
        if u is None:
            z0 = self.x - self.r
            c = self.v + w * z0
            self.x = self.r + (z0 + c * h) * E
            self.v = (self.v - w * c * h) * E
            return
        p = 2.0 / w * u
        zh0 = self.x - self.r + p
        zd0 = self.v - u
        c = zd0 + w * zh0
        self.r = self.r + u * h
        self.x = self.r + (zh0 + c * h) * E - p
        self.v = u + (zd0 - w * c * h) * E

    def advance(self, dt: float) -> None:
        """One step of ``dt`` [s] toward the targets (nothing when settled)."""
        if not self._moving:
            return
        if not 0.0 < dt <= 1.0:
            check_range("dt", dt, 0.0, 1.0, lo_open=True, unit="s")
        if self._ramping:
            vmax = self.smoothing.max_speed
            gap = self.target - self.r
            dist = np.sqrt((gap * gap).sum(axis=1, keepdims=True))
            h1 = np.minimum(dist / vmax, dt)  # time the virtual target still moves in this step
            self._follow(gap * (vmax / np.maximum(dist, 1e-300)), h1)
            arrived = h1[:, 0] < dt
            self.r[arrived] = self.target[arrived]  # exactly (no rounding left over)
            self._ramping = not arrived.all()
            self._follow(None, dt - h1)
        else:
            self._follow(None, dt)
        if self._ramping:
            return
        e2 = ((self.x - self.target) ** 2).sum(axis=1)
        v2 = (self.v * self.v).sum(axis=1)
        if (e2 < SETTLE_POSITION**2).all() and (v2 < SETTLE_SPEED**2).all():
            self.x, self.v = self.target.copy(), np.zeros_like(self.v)
            self._moving = False


@dataclass(frozen=True)
class ObstacleMotion:
    """A scripted scene: one motion per obstacle, their radii, optionally through a feed.

    Frozen and picklable (a batch run's spec carries it to a worker process).
    """

    motions: tuple[Motion, ...]
    """One motion per obstacle."""
    radii: tuple[float, ...] = ()
    """Radii [m]; empty: point obstacles."""
    smoothing: Smoothing | None = None
    """If set, the simulation sees the motions' positions through a :class:`PositionFilter`
    updated every step (as the server's drags); else the positions as they are ("raw")."""
    label: str = field(default="", compare=False)
    """What the script is, for summaries."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "motions", _check_motions(self.motions))
        object.__setattr__(self, "radii", tuple(float(r) for r in self.radii))
        if self.radii and len(self.radii) != len(self.motions):
            raise InvalidParameter(f"got {len(self.motions)} motions but {len(self.radii)} radii")
        if self.smoothing is not None and not isinstance(self.smoothing, Smoothing):
            raise InvalidParameter(f"smoothing must be a Smoothing or None, got {self.smoothing!r}")
        self.at(0.0)  # validates positions and radii

    def at(self, t: float) -> Obstacles:
        """The scripted (unsmoothed) obstacles at ``t`` [s]."""
        return obstacles_at(self.motions, self.radii or None, t)


class ScriptedObstacles:
    """Runs an :class:`ObstacleMotion` alongside a simulation: call :meth:`at` before each step.

    Raw: the motions' positions and velocities at the step's time. Smoothed: the motions'
    positions are the targets of a :class:`PositionFilter` (as the server's drags are), and
    the step sees its state; for a :class:`Step` that is ``Step(..., smoothing).position(t)``.
    """

    def __init__(self, motion: ObstacleMotion) -> None:
        self.motion = motion
        first = motion.at(0.0)
        self.filter = None if motion.smoothing is None else PositionFilter(first.centres, motion.smoothing)
        self._t: float | None = None

    def at(self, t: float) -> Obstacles:
        """The obstacles the step at time ``t`` [s] sees (times must increase)."""
        raw = self.motion.at(t)
        f = self.filter
        if f is None:
            return raw
        if self._t is not None:
            f.advance(t - self._t)  # to t, toward the target set at the previous step
        self._t = t
        f.set_target(raw.centres)
        return Obstacles.of(f.x, raw.radii, f.v)
