"""Run specifications: the scenes of section 6, one closed-loop run as a named parameter set.

A :class:`RunSpec` says everything a run needs (scene, objective, gains, step, task speed);
an experiment is a list of them. Specs are frozen and picklable, so a process pool can run
them; nothing here simulates.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cache
from typing import TYPE_CHECKING, Any, Literal

from robot import controller as ctl
from robot.errors import InvalidParameter
from robot.objectives import METHODS, EscapeVelocity, Objective, ReferencedEscapeVelocity, make_objective
from robot.params import default, param
from robot.trajectory import Line, Trajectory

if TYPE_CHECKING:  # Pinocchio loads only when a run needs the model (``run --help`` stays light)
    from robot import model as rm
    from robot.motion import ObstacleMotion
    from robot.sim import Obstacles

PLANAR_OBSTACLES = ((0.04, 0.0, 0.65), (0.14, 0.0, 0.32))
"""Section 6.1 point obstacles ob_1, ob_2 [m]."""
BENCHMARK_OBSTACLES = ((0.0, -0.06, 0.6),)
"""Section 6.2 point obstacle [m]."""
PLANAR_TASK_AXES = (0, 2)
"""World axes of the tip held in section 6.1: x and z."""
PLANAR_DURATION = default("duration")
"""Length of the 6.1 runs [s] (the paper does not state it)."""
LINE_DIRECTION = (-1.0, 0.0, 0.0)
"""Direction of the section 6.2 line (SPEC reading of Fig. 11: in -x)."""
LINE_LENGTH = 0.40
"""Length of the section 6.2 line [m]."""
LINE_RAMP = 1.0
"""Acceleration and deceleration time of the line's trapezoidal speed [s]."""
LINE_PEAK_SPEED = LINE_LENGTH / LINE_RAMP
"""Fastest cruise speed the line reaches: beyond it the two ramps meet (a triangle) [m/s]."""
RUN_PAST_END = 2.0
"""Simulated time after the line's end (section 6.2: "run 2 s past its end") [s]."""
AFTER_S = 4.0
"""Time after which the paper bounds the tracking error (0.2 mm after 4 s) [s]."""
PAPER_V_M = default("v_m")
"""Section 6.2 escape velocity v_m [m/s] (20)."""
PAPER_LAMBDA = default("length_scale")
"""The paper's exp(-d) with d in metres: lambda = 1 m."""
PAPER_SPEED = default("task_speed")
"""Section 6.2 cruise speed of the line [m/s] (0.06)."""
PAPER_VM = (0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0)
"""Fig. 16 escape velocities v_m [m/s]."""
FIG17_V_M = 5.0
"""Fig. 17 escape velocity v_m [m/s]."""
PAPER_SPEEDS = (0.06, 0.24, 0.48)
"""Fig. 17 cruise speeds [m/s]."""
LAMBDAS = (1.0, 0.3, 0.1, 0.03, 0.01, 0.003, 0.001)
"""Length scales of the lambda sweep [m]."""
V_REF_GRID = (0.1, 0.3, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0)
"""Escape speeds at link two's initial clearance for the Fig. 16 threshold search [m/s]."""
SPARSE_V_REF_GRID = (0.03, 0.3, 3.0)
"""Coarser grid reaching lower, used instead where even the smallest ``v_m = v_ref exp(d0 /
lambda)`` of :data:`V_REF_GRID` exceeds :data:`V_M_MAX` (lambda <= 0.01 m at d0 = 0.1 m): the
threshold falls as lambda shrinks (at lambda <= 3 mm link two stays clear even at 0.03 m/s),
so there the search reaches lower, in fewer runs."""
CLEARANCE_MM = 50.0
"""Link two's minimum distance that counts as "kept clear" in the threshold search [mm]
(half its initial 100 mm clearance in the benchmark)."""
V_M_MAX = param("v_m").hi
"""Largest v_m that :class:`EscapeVelocity` accepts [m/s]; beyond it the same law is
evaluated as :class:`ReferencedEscapeVelocity`."""
UPPER_ARM = "upper_arm"
"""The paper's "link two"."""
APPROACH_START = (0.276, 0.30, 0.677)
"""Start of the obstacle that approaches the forearm (``moving-obstacle``) [m]: 0.30 m to the
side (+y) of the forearm's midpoint at q0 (elbow (0.139, 0, 0.597), wrist (0.413, 0, 0.756))."""
APPROACH_END = (0.276, 0.0, 0.677)
"""Where that obstacle stops [m]: on the forearm's axis at q0 (0.4 mm from it), so that an arm
that does not avoid it is hit (inside the 40 mm capsule)."""
APPROACH_SPEED = 0.2
"""Speed of the approaching obstacle, along -y [m/s]."""
FEEDING_SPEED = 0.1
"""Cruise speed of the spoon from plate to mouth [m/s] (``robot.feeding_scene.CRUISE_SPEED``)."""

Geometry = Literal["paper", "fitted"]
"""Collision geometry of the arm (:func:`robot.model.load`): the paper's four thin capsules,
or the primitives fitted to the drawn arm with self-collision pairs."""


@dataclass(frozen=True)
class Reading:
    """How the arm's own limits and body are read: the options a named reading sets."""

    limit_avoidance: Literal["off", "on"]
    """The arm's position, speed and torque limits ranked above the obstacles in the
    controller (``ControllerParams.limits``)."""
    joint_limits: Literal["flag", "clamp"]
    """What the plant does at a position limit (``SimParams.joint_limits``)."""
    torque_limits: Literal["flag", "saturate"]
    """What the plant does past an effort limit (``SimParams.torque_limits``)."""
    geometry: Geometry
    """Collision geometry (``robot.model.load(geometry=...)``)."""


READINGS: dict[str, Reading] = {
    "paper": Reading("off", "flag", "flag", "paper"),
    "arm": Reading("on", "flag", "flag", "fitted"),
}
"""``--reading``: ``paper`` as the paper ran it (no limits in the controller, limits only
flagged in the plant, its four capsules); ``arm`` the arm's own limits ranked above the
obstacles in the controller and the geometry fitted to the drawn arm with its self-collision
pairs. The plant still only flags limits in both, so that an excursion is counted, not hidden."""


def reading_of(limit_avoidance: str, joint_limits: str, torque_limits: str, geometry: str) -> str:
    """The name of the reading these options make, or ``custom`` if none of :data:`READINGS`."""
    for name, r in READINGS.items():
        if (r.limit_avoidance, r.joint_limits, r.torque_limits, r.geometry) == (
            limit_avoidance,
            joint_limits,
            torque_limits,
            geometry,
        ):
            return name
    return "custom"


Scene = Literal["planar", "benchmark", "approach", "feeding"]
"""``planar`` (6.1: reduced arm, tip held), ``benchmark`` (6.2: full arm, the line task),
``approach`` (ours: full arm, tip held at its q0 position, an obstacle coming at the forearm),
``feeding`` (ours: the arm with the spoon feeding a seated patient, :mod:`robot.feeding_scene`)."""


@dataclass(frozen=True)
class Preset:
    """An experiment's defaults for the options a user may set or sweep (the paper's values)."""

    methods: tuple[str, ...]
    """Objectives run (``--method``)."""
    v_m: tuple[float, ...]
    """Escape velocities v_m [m/s] (``--vm``)."""
    length_scale: tuple[float, ...]
    """Length scales lambda of Eq. (18) [m] (``--lambda``)."""
    speed: tuple[float, ...]
    """Cruise speeds of the line [m/s] (``--speed``); empty: the experiment holds the tip."""


PRESETS: dict[str, Preset] = {
    "planar-two-obstacles": Preset(tuple(METHODS), (PAPER_V_M,), (PAPER_LAMBDA,), ()),
    "benchmark": Preset((EscapeVelocity.name,), (PAPER_V_M,), (PAPER_LAMBDA,), (PAPER_SPEED,)),
    "sweep-vm": Preset((EscapeVelocity.name,), PAPER_VM, (PAPER_LAMBDA,), (PAPER_SPEED,)),
    "sweep-speed": Preset((EscapeVelocity.name,), (FIG17_V_M,), (PAPER_LAMBDA,), PAPER_SPEEDS),
    "sweep-lambda": Preset((EscapeVelocity.name,), (PAPER_V_M,), LAMBDAS, (PAPER_SPEED,)),
    "moving-obstacle": Preset(tuple(METHODS), (PAPER_V_M,), (PAPER_LAMBDA, 0.1), (PAPER_SPEED,)),
    "feeding": Preset(tuple(METHODS), (PAPER_V_M,), (PAPER_LAMBDA, 0.1), (FEEDING_SPEED,)),
    "barrier-qp": Preset(("escape-velocity", "cbf-qp"), (PAPER_V_M,), (PAPER_LAMBDA,), (PAPER_SPEED,)),
}
"""Every experiment's preset; its runs take these values where an option was not given
(``feeding``: its escape-velocity runs are matched to the 6.2 run's initial null-space speed,
the paper's v_m runs once beside them, :mod:`app.experiments.feeding`)."""
EXPERIMENTS = tuple(PRESETS)
"""Every experiment of ``lwa4-avoid run``."""
RUN_ALL = tuple(name for name in EXPERIMENTS if name not in ("feeding", "barrier-qp"))
"""What ``run all`` runs, in order: the paper's section 6 and the moving obstacles, all under
the reading the options give. ``feeding`` has its own reading (the arm's limits on, the fitted
geometry with the spoon) and runs on its own, as does ``barrier-qp`` (every scene again, the
escape velocity beside the control-barrier QP)."""


def single(flag: str, given: tuple[Any, ...] | None, preset: tuple[Any, ...]) -> Any:
    """The one value of option ``--flag`` (or of the preset, if it was not given).

    Raises:
        InvalidParameter: a list of several values for an experiment that takes one.
    """
    values = preset if given is None else given
    if len(values) != 1:
        raise InvalidParameter(f"--{flag} takes one value for this experiment, got {len(values)}")
    return values[0]


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run: a named parameter set. Picklable, so a process pool can run it."""

    label: str
    """Short name, also the CSV file stem."""
    scene: Scene
    """``planar`` (section 6.1), ``benchmark`` (section 6.2), ``approach`` or ``feeding`` (:data:`Scene`)."""
    method: str
    """Objective name (``escape-velocity``, ``reciprocal``, ``min-distance``, ``squared-distance``)."""
    controller: ctl.ControllerParams
    """Gains and options of Eq. (11)-(13)."""
    dt: float = default("dt")
    """Fixed step [s]."""
    duration: float | None = None
    """Simulated time [s]; ``None``: 6.1 default, or the line's duration + :data:`RUN_PAST_END`."""
    v_m: float = PAPER_V_M
    """Maximum escape speed of Eq. (18) [m/s] (escape-velocity only)."""
    length_scale: float = PAPER_LAMBDA
    """lambda of Eq. (18) [m]."""
    v_ref: float | None = None
    """If set: escape speed at ``d_ref`` instead of ``v_m`` [m/s]."""
    d_ref: float = 0.0
    """Reference distance of ``v_ref`` [m]."""
    gain: float = default("gain")
    """Gain k of a baseline objective (units depend on the method)."""
    speed: float = PAPER_SPEED
    """Cruise speed of the benchmark line [m/s]."""
    joint_limits: Literal["flag", "clamp"] = "flag"
    """Plant behaviour at the position limits."""
    torque_limits: Literal["flag", "saturate"] = "flag"
    """Plant behaviour past the effort limits."""
    geometry: Geometry = "paper"
    """Collision geometry of the arm (:data:`Geometry`)."""
    csv_rate: float = 100.0
    """Rate of the stored time series [Hz]."""
    extra: tuple[tuple[str, Any], ...] = ()
    """Additional (key, value) pairs copied into the run's summary."""
    obstacle_motion: ObstacleMotion | None = None
    """Scripted obstacles (:mod:`robot.motion`), set before every step in place of the
    scene's static ones; ``None``: the scene's obstacles, still."""
    detail: tuple[float, float] | None = None
    """Time window [s] whose torques are also kept at the full step rate (``t_detail``,
    ``tau_detail`` of the series), for one-step events."""


@dataclass(frozen=True)
class Options:
    """Validated command-line options (see :mod:`app.experiments.cli`)."""

    controller: ctl.ControllerParams
    dt: float
    duration: float | None
    vm: tuple[float, ...] | None
    lam: tuple[float, ...] | None
    speed: tuple[float, ...] | None
    methods: tuple[str, ...] | None
    joint_limits: Literal["flag", "clamp"]
    vref: tuple[float, ...]
    clearance_mm: float
    jobs: int
    progress: bool
    torque_limits: Literal["flag", "saturate"] = "flag"
    geometry: Geometry = "paper"

    @property
    def reading(self) -> str:
        """The name of the reading the options make (:func:`reading_of`)."""
        return reading_of(self.controller.limits, self.joint_limits, self.torque_limits, self.geometry)

    def params(self) -> dict[str, Any]:
        """The options every experiment shares, for ``summary.json``."""
        return {
            "controller": asdict(self.controller),
            "dt": self.dt,
            "duration": self.duration,
            "joint_limits": self.joint_limits,
            "reading": self.reading,
            "limit_avoidance": self.controller.limits,
            "torque_limits": self.torque_limits,
            "geometry": self.geometry,
        }


@cache
def scene_robot(scene: Scene, geometry: Geometry = "paper") -> rm.RobotModel:
    """The model of a scene (loaded once per process and geometry): 6.1 locks joints 1, 3, 5, 7 at q0;
    feeding carries the spoon."""
    from robot import model as rm

    if scene == "feeding":
        return rm.load(geometry=geometry, tool="spoon")
    return rm.planar_model(geometry=geometry) if scene == "planar" else rm.load(geometry=geometry)


def scene_obstacles(scene: Scene) -> Obstacles:
    """The obstacles of a scene (the paper's points; the approaching one, the patient at their start)."""
    from robot.sim import Obstacles

    if scene == "feeding":
        from robot.feeding_scene import patient_motion

        return patient_motion().at(0.0)
    if scene == "approach":
        return Obstacles.of([APPROACH_START])
    return Obstacles.of(PLANAR_OBSTACLES if scene == "planar" else BENCHMARK_OBSTACLES)


def scene_line(start: tuple[float, float, float], speed: float) -> Line:
    """The section 6.2 line from ``start`` at cruise ``speed`` [m/s]."""
    return Line(start, direction=LINE_DIRECTION, length=LINE_LENGTH, speed=speed, ramp=LINE_RAMP)


def make_run_objective(spec: RunSpec) -> Objective:
    """The objective a spec describes (:class:`EscapeVelocity` whenever v_m is in its range)."""
    if spec.method != EscapeVelocity.name:
        return make_objective(spec.method, gain=spec.gain)
    if spec.v_ref is None:
        return EscapeVelocity(v_m=spec.v_m, length_scale=spec.length_scale)
    ref = ReferencedEscapeVelocity(v_ref=spec.v_ref, length_scale=spec.length_scale, d_ref=spec.d_ref)
    if ref.v_m <= V_M_MAX:
        return EscapeVelocity(v_m=ref.v_m, length_scale=spec.length_scale)
    return ref


def run_duration(spec: RunSpec, trajectory: Trajectory) -> float:
    """Simulated time of a run [s]: the spec's, else the line's end + 2 s, else the 6.1 default."""
    if spec.duration is not None:
        return spec.duration
    if isinstance(trajectory, Line):
        return trajectory.duration + RUN_PAST_END
    return PLANAR_DURATION
