"""Live settings of the page and options of the server.

Everything the page can change is one frozen :class:`Settings`; a GUI edit builds a new one
with ``dataclasses.replace`` (which re-validates it) and publishes it whole. Defaults come
from the parameter table (:mod:`robot.params`), ranges from its narrowings in
:mod:`app.core.ranges`. The settings turn into the library's :class:`robot.sim.SimParams`
with :meth:`Settings.sim_params`.

Baselines (the ghost arm of compare mode) get their gain by the rule *equal escape speed at
d_ref*: at the matching distance ``d_ref`` they ask for the same escape speed as the escape
velocity does, ``k = s_ev(d_ref) / s_1(d_ref)`` with ``s_1`` the baseline's escape speed at
unit gain (:func:`robot.matching.equal_escape_speed_gain`). This is the server's rule, shown
on the page; it is not the rule of the paper runs (equal initial null-space speed).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from app.core.ranges import RANGES
from app.core.scenes import SCENES
from app.core.tasks import TASKS, TaskName
from robot import controller as ctl
from robot.errors import InvalidParameter, check_range
from robot.matching import equal_escape_speed_gain
from robot.objectives import METHODS, BarrierQp, EscapeVelocity, Objective, make_objective
from robot.sim import SimParams

BASELINES: tuple[str, ...] = tuple(m for m in METHODS if m != EscapeVelocity.name)
"""The methods the ghost arm can run beside the escape velocity: the three distance-based
objectives of section 2 and the control-barrier QP."""


@dataclass(frozen=True)
class Settings:
    """Every live parameter of the page. Units in the field docstrings; ranges in RANGES."""

    method: str = EscapeVelocity.name
    """Objective of the main arm (one of ``robot.objectives.METHODS``)."""
    v_m: float = RANGES["v_m"].default
    """Maximum escape speed v_m of Eq. (18) [m/s]."""
    length_scale: float = RANGES["length_scale"].default
    """Decay length lambda of Eq. (18) [m]."""
    match_distance: float = RANGES["match_distance"].default
    """Distance d_ref of the baselines' gain rule, equal escape speed at d_ref [m]."""
    kp: float = RANGES["kp"].default
    """K_p of Eq. (11) [1/s^2]."""
    kv: float = RANGES["kv"].default
    """K_v of Eq. (11) [1/s]."""
    kn: float = RANGES["kn"].default
    """K_N of Eq. (13) [1/s]."""
    damping: float = RANGES["damping"].default
    """Largest damping of the pseudo-inverse, reached at a singularity [m]."""
    compensation: ctl.Compensation = "gravity"
    """N of Eq. (11): "gravity" (section 6.2) or "full" (Coriolis + gravity)."""
    limit_avoidance: Literal["on", "off"] = "on"
    """The arm's position, speed and torque limits ranked above the obstacle sub-task ("on", the
    page's default) or left out of the controller as in the paper ("off")."""
    joint_limits: Literal["flag", "clamp"] = "flag"
    """What the plant does at a position limit: flag it, or hold the joint there."""
    torque_limits: Literal["flag", "saturate"] = "flag"
    """What the plant does with a torque past its effort limit: flag it, or clip it."""
    task: TaskName = "line"
    """Desired tip motion (see TASKS)."""
    task_speed: float = RANGES["task_speed"].default
    """Cruise speed of the line tasks [m/s]."""
    compare: str = "off"
    """Baseline run by the ghost arm, or "off"."""
    cbf_k1: float = RANGES["cbf_k1"].default
    """Barrier damping k1 of the QP method [1/s]."""
    cbf_k2: float = RANGES["cbf_k2"].default
    """Barrier stiffness k2 of the QP method [1/s^2]."""
    d_safe: float = RANGES["d_safe"].default
    """Clearance the QP method keeps [m]."""
    cbf_influence: float = RANGES["cbf_influence"].default
    """Distance within which a pair enters the QP [m]."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InvalidParameter(f"method must be one of {sorted(METHODS)}, got {self.method!r}")
        if self.compare != "off" and self.compare not in METHODS:
            raise InvalidParameter(f"compare must be 'off' or one of {sorted(METHODS)}, got {self.compare!r}")
        if self.task not in TASKS:
            raise InvalidParameter(f"task must be one of {TASKS}, got {self.task!r}")
        if self.limit_avoidance not in ("on", "off"):
            raise InvalidParameter(f"limit_avoidance must be 'on' or 'off', got {self.limit_avoidance!r}")
        for name, row in RANGES.items():
            row.check(getattr(self, name))
        # The library checks the rest (compensation, objective gains) with its own messages.
        self.sim_params()
        if self.compare != "off":
            self.sim_params(self.compare)

    def controller(self) -> ctl.ControllerParams:
        """The controller gains of Eq. (11)-(13)."""
        return ctl.ControllerParams(
            kp=self.kp,
            kv=self.kv,
            kn=self.kn,
            damping=self.damping,
            compensation=self.compensation,
            limits=self.limit_avoidance,
        )

    def escape_velocity(self) -> EscapeVelocity:
        """The escape velocity of Eq. (17)-(18) with this ``v_m`` and length scale."""
        return EscapeVelocity(v_m=self.v_m, length_scale=self.length_scale)

    def objective(self, method: str | None = None) -> Objective:
        """The sub-task objective of ``method`` (default: the main arm's).

        A baseline's gain follows the rule *equal escape speed at d_ref* (d_ref =
        ``match_distance``), capped at the table's largest gain; the QP method takes its barrier
        parameters from these settings.
        """
        method = self.method if method is None else method
        ev = self.escape_velocity()
        if method == EscapeVelocity.name:
            return ev
        if method == BarrierQp.name:
            return BarrierQp(k1=self.cbf_k1, k2=self.cbf_k2, d_safe=self.d_safe, influence=self.cbf_influence)
        return make_objective(method, gain=equal_escape_speed_gain(method, ev, self.match_distance))

    def sim_params(self, method: str | None = None) -> SimParams:
        """The library's parameters for the main arm (or for ``method``)."""
        return SimParams(
            controller=self.controller(),
            objective=self.objective(method),
            joint_limits=self.joint_limits,
            torque_limits=self.torque_limits,
        )


@dataclass(frozen=True)
class ServeOptions:
    """How the server runs (command-line options that are not live settings)."""

    host: str = "127.0.0.1"
    """Bind address (loopback by default: the page has no authentication)."""
    port: int = 8080
    """TCP port (0 = any free port)."""
    scene: str = "paper-6.2"
    """Initial preset scene (see SCENES)."""
    export_dir: str = "out/exports"
    """The only folder exports are written to."""
    geometry: str = "fitted"
    """The arm's collision geometry: "fitted" (primitives fitted to the drawn arm, self-collision
    pairs; what touches the drawn arm counts as contact) or "paper" (the paper's 4 thin capsules)."""
    settings: Settings = field(default_factory=Settings)

    def __post_init__(self) -> None:
        if self.scene not in SCENES:
            raise InvalidParameter(f"scene must be one of {sorted(SCENES)}, got {self.scene!r}")
        check_range("port", self.port, 0, 65535)
        if self.geometry not in ("fitted", "paper"):
            raise InvalidParameter(f"geometry must be 'fitted' or 'paper', got {self.geometry!r}")
