"""The study's seeded scene generator: three families, each scene a function of (seed, family, index).

Every scene is drawn by its own generator, ``numpy.random.default_rng([seed, family code,
index])``, so its content never depends on which worker draws it or in what order. A draw
that makes an invalid scene (an obstacle touching or within :data:`MIN_START_CLEARANCE` of the
arm at the start, a task end out of reach) is rejected and drawn again from the same
generator: the scene stays a function of its three numbers.

Families and their distributions (every length in metres, every draw uniform unless said):

* ``spheres`` -- the full arm at the project's q0 (fitted geometry, flange), the tip on a
  straight line from its q0 position: direction uniform on the sphere, length in
  :data:`SPHERES_LINE_LENGTH`, the 6.2 line's cruise speed (``task_speed``) and 1 s ramps, its end
  inside the arm's reach less :data:`REACH_MARGIN` and above :data:`MIN_END_HEIGHT`. 1 to 4
  spheres of radius :data:`SPHERES_RADIUS`, each placed around an anchor: a point of the tip's
  path (probability 1/2) or of the arm's skeleton at q0 (the segments base - shoulder - elbow -
  wrist - tip), in a direction uniform on the sphere, its centre ``radius + gap`` from the
  anchor, gap in :data:`SPHERES_GAP`.
* ``planar`` -- section 6.1 (joints 1, 3, 5, 7 locked, tip held in x and z): the paper's two
  point obstacles moved by up to :data:`PLANAR_SHIFT` in x and z and :data:`PLANAR_SHIFT_Y` in y,
  radii in :data:`PLANAR_RADIUS`.
* ``feeding`` -- :mod:`robot.feeding_scene` with the spoon: the patient scaled by a factor in
  :data:`FEEDING_SCALE` about the seat point under the trunk, moved by up to
  :data:`FEEDING_SHIFT_X` (toward the arm or away) and :data:`FEEDING_SHIFT_Y` (sideways), the
  head's nod and turn of amplitude, frequency and phase drawn from :data:`NOD_RANGES` and
  :data:`TURN_RANGES`; the spoon goes from the plate (not moved) to the moved mouth by the mouth
  rule (its tip 15 mm from the lips), looped.

**On the tip's own path.** A scene is flagged ``on_path`` when at some time of the run an
obstacle's surface comes within the tool's radius (:data:`TOOL_RADIUS`) of the *desired* tip
position at that time: the task itself drives the tool into it and no null-space motion can
avoid it. Flagged scenes are run like the others and reported apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cache
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from app.experiments.specs import LINE_RAMP, PAPER_SPEED, PLANAR_OBSTACLES, scene_robot
from robot import description as desc
from robot import feeding_scene as fs
from robot import patient as pt
from robot.errors import InvalidParameter
from robot.params import default

if TYPE_CHECKING:
    from robot.model import RobotModel
    from robot.motion import ObstacleMotion
    from robot.trajectory import Trajectory

FloatArray = npt.NDArray[np.float64]
Point = tuple[float, float, float]

FAMILIES = ("spheres", "planar", "feeding")
"""The scene families, in the order of the tables."""
FAMILY_CODE = {name: k for k, name in enumerate(FAMILIES)}
"""A family's number in the scene seed ``(seed, code, index)``."""
MAX_SEED = 2**63 - 1
"""Largest seed accepted."""
MAX_DRAWS = 200
"""Draws tried for one valid scene before giving up."""
MIN_START_CLEARANCE = 0.01
"""Least distance of every obstacle to the arm at the start [m]."""
REACH_MARGIN = 0.1
"""How far inside the arm's reach ball the task's end must stay [m]."""
MIN_END_HEIGHT = 0.15
"""Lowest height of the spheres family's line end above the base plane [m]."""
TOOL_RADIUS = {"spheres": desc.CAPSULE_RADIUS, "planar": desc.CAPSULE_RADIUS, "feeding": desc.SPOON_BOWL_WIDTH / 2}
"""Radius of the body around the tracked point [m]: the flange's 40 mm capsule, the bowl's half width."""
PATH_SAMPLES_DT = 0.02
"""Time between two samples of the on-path check [s]."""
SPHERES_LINE_LENGTH = (0.15, 0.35)
"""Length of the spheres family's line [m]."""
SPHERES_COUNT = (1, 4)
"""Fewest and most spheres of a ``spheres`` scene."""
SPHERES_RADIUS = (0.02, 0.06)
"""Sphere radii of the ``spheres`` family [m]."""
SPHERES_GAP = (0.04, 0.15)
"""Distance of a sphere's surface from its anchor point [m]."""
PLANAR_SHIFT, PLANAR_SHIFT_Y = 0.03, 0.02
"""Largest move of a 6.1 obstacle in x and z, and in y [m]."""
PLANAR_RADIUS = (0.0, 0.02)
"""Radii of the 6.1 obstacles [m] (the paper's are points)."""
FEEDING_SCALE = (0.92, 1.08)
"""Size factor of the patient (about the spread of the survey's 5th to 95th percentiles of sitting height)."""
FEEDING_SHIFT_X, FEEDING_SHIFT_Y = 0.03, 0.05
"""Largest move of the patient along x (toward or away from the arm) and y [m]."""
NOD_RANGES = ((math.radians(5.0), math.radians(15.0)), (0.05, 0.15))
"""The nod's amplitude [rad] and frequency [Hz] ranges (the scene's own: 10 deg, 0.1 Hz); phase uniform."""
TURN_RANGES = ((math.radians(5.0), math.radians(25.0)), (0.03, 0.1))
"""The turn's amplitude [rad] and frequency [Hz] ranges (the scene's own: 15 deg, 0.06 Hz); phase uniform."""


@dataclass(frozen=True)
class Scene:
    """One generated scene: picklable, everything a run needs besides the method."""

    family: str
    index: int
    seed: int
    centres: tuple[Point, ...]
    """Obstacle centres at t = 0 [m]."""
    radii: tuple[float, ...]
    """Obstacle radii [m]."""
    line: tuple[Point, Point, float] | None
    """Tip line ``(start, unit direction, length [m])``; ``None``: the tip is held at its start."""
    speed: float
    """Cruise speed of the line [m/s]."""
    head: tuple[tuple[float, float, float], tuple[float, float, float], Point] | None = None
    """Feeding only: the nod's and the turn's (amplitude [rad], frequency [Hz], phase [rad]) and the pivot [m]."""
    moving: tuple[int, ...] = ()
    """Indices of the obstacles carried by the head."""
    start_clearance: float = math.nan
    """Least arm-obstacle distance at t = 0 [m]."""
    on_path: bool = False
    """An obstacle on the tip's own path (module docstring)."""
    draws: int = 1
    """Draws it took to get a valid scene."""


def check_seed(seed: object) -> int:
    """``seed`` as an int in [0, :data:`MAX_SEED`] or :class:`InvalidParameter` naming it."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) <= MAX_SEED:
        raise InvalidParameter(f"seed must be an integer in [0, {MAX_SEED}], got {seed!r}")
    return int(seed)


def check_family(family: object) -> str:
    """``family`` if it is one of :data:`FAMILIES`, else :class:`InvalidParameter` naming it."""
    if family not in FAMILIES:
        raise InvalidParameter(f"family must be one of {list(FAMILIES)}, got {family!r}")
    return str(family)


def robot_of(family: str) -> RobotModel:
    """The arm of a family (fitted geometry; loaded once per process)."""
    scene = {"spheres": "benchmark", "planar": "planar", "feeding": "feeding"}[check_family(family)]
    return scene_robot(scene, "fitted")  # type: ignore[arg-type]


@cache
def _start(family: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(q0, tip position at q0, skeleton points at q0 (k, 3))`` of a family's arm."""
    import pinocchio as pin

    from robot.model import q0_of

    robot = robot_of(family)
    q0 = fs.feeding_q0() if family == "feeding" else q0_of(robot)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q0)
    tip = np.array(data.oMf[robot.tool_frame_id].translation)
    joints = [np.array(data.oMi[j].translation) for j in range(1, robot.model.njoints)]
    return q0, tip, np.array([np.zeros(3), *joints, tip])


def q0_of_family(family: str) -> FloatArray:
    """The start configuration of a family's arm [rad]."""
    return _start(family)[0].copy()


def start_clearance(family: str, centres: FloatArray, radii: FloatArray) -> float:
    """Least surface distance of the arm at its start to the spheres [m] (the step's own distances)."""
    import pinocchio as pin

    from robot.distances import distances_at

    robot = robot_of(family)
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, _start(family)[0])
    table = np.ascontiguousarray(np.column_stack([centres, radii]).reshape(-1, 4))
    return float(distances_at(robot, data, table).d.min())


def _unit(rng: np.random.Generator) -> FloatArray:
    while True:
        u = rng.normal(size=3)
        n = float(np.linalg.norm(u))
        if n > 1e-6:
            return u / n


def _t(p: FloatArray) -> Point:
    return (float(p[0]), float(p[1]), float(p[2]))


def _reachable(family: str, end: FloatArray) -> bool:
    robot = robot_of(family)
    return float(np.linalg.norm(end - robot.reach_centre)) < robot.reach - REACH_MARGIN


def _draw_spheres(rng: np.random.Generator) -> tuple[FloatArray, FloatArray, tuple[Point, Point, float]] | None:
    _, tip, skeleton = _start("spheres")
    u = _unit(rng)
    length = rng.uniform(*SPHERES_LINE_LENGTH)
    end = tip + length * u
    if end[2] < MIN_END_HEIGHT or not _reachable("spheres", end):
        return None
    n = int(rng.integers(SPHERES_COUNT[0], SPHERES_COUNT[1] + 1))
    centres, radii = np.zeros((n, 3)), np.zeros(n)
    for k in range(n):
        if rng.random() < 0.5:
            anchor = tip + rng.uniform(0.0, length) * u
        else:
            seg = int(rng.integers(0, len(skeleton) - 1))
            anchor = skeleton[seg] + rng.random() * (skeleton[seg + 1] - skeleton[seg])
        radii[k] = rng.uniform(*SPHERES_RADIUS)
        centres[k] = anchor + (radii[k] + rng.uniform(*SPHERES_GAP)) * _unit(rng)
    return centres, radii, (_t(tip), _t(u), float(length))


def _draw_planar(rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    base = np.array(PLANAR_OBSTACLES, dtype=float)
    shift = rng.uniform(-1.0, 1.0, size=base.shape) * np.array([PLANAR_SHIFT, PLANAR_SHIFT_Y, PLANAR_SHIFT])
    return base + shift, rng.uniform(*PLANAR_RADIUS, size=len(base))


@dataclass(frozen=True)
class _Patient:
    scale: float
    shift: FloatArray

    def __call__(self, p: FloatArray | Point) -> FloatArray:
        anchor = np.array([pt.TORSO_X, 0.0, pt.seat_z()])
        return anchor + self.scale * (np.asarray(p, dtype=float) - anchor) + self.shift


def _draw_feeding(rng: np.random.Generator) -> tuple[FloatArray, FloatArray, Point, tuple]:
    move = _Patient(
        rng.uniform(*FEEDING_SCALE),
        np.array([rng.uniform(-FEEDING_SHIFT_X, FEEDING_SHIFT_X), rng.uniform(-FEEDING_SHIFT_Y, FEEDING_SHIFT_Y), 0.0]),
    )
    spheres = pt.patient_spheres()
    centres = np.array([move(s.centre) for s in spheres])
    radii = np.array([move.scale * s.radius for s in spheres])
    mouth = move(pt.lips()) + (pt.MOUTH_GAP + desc.SPOON_BOWL_LENGTH / 2) * pt.FORWARD
    swings = tuple(
        (float(rng.uniform(*amp)), float(rng.uniform(*freq)), float(rng.uniform(0.0, 2 * math.pi)))
        for amp, freq in (NOD_RANGES, TURN_RANGES)
    )
    return centres, radii, _t(mouth), (*swings, _t(move(pt.neck_pivot())))


def _scene_of(family: str, index: int, seed: int, rng: np.random.Generator, draws: int) -> Scene | None:
    """One draw; ``None`` if it is invalid."""
    speed = PAPER_SPEED
    head, moving = None, ()
    line: tuple[Point, Point, float] | None
    if family == "spheres":
        got = _draw_spheres(rng)
        if got is None:
            return None
        centres, radii, line = got
    elif family == "planar":
        centres, radii = _draw_planar(rng)
        line = None
    else:
        centres, radii, mouth, head = _draw_feeding(rng)
        if not _reachable(family, np.array(mouth)):
            return None
        plate = pt.plate_point()
        d = np.array(mouth) - plate
        line = (_t(plate), _t(d / np.linalg.norm(d)), float(np.linalg.norm(d)))
        speed = fs.CRUISE_SPEED
        moving = tuple(k for k, s in enumerate(pt.patient_spheres()) if s.name in pt.HEAD)
    clearance = start_clearance(family, centres, radii)
    if not clearance >= MIN_START_CLEARANCE:
        return None
    scene = Scene(
        family,
        index,
        seed,
        tuple(_t(c) for c in centres),
        tuple(float(r) for r in radii),
        line,
        speed,
        head=head,
        moving=moving,
        start_clearance=clearance,
        draws=draws,
    )
    return replace(scene, on_path=on_tip_path(scene, default("duration")))


def generate(seed: int, family: str, index: int) -> Scene:
    """The scene ``index`` of ``family`` under ``seed`` (module docstring).

    Raises:
        InvalidParameter: a bad seed, family or index; no valid draw in :data:`MAX_DRAWS`.
    """
    seed, family = check_seed(seed), check_family(family)
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
        raise InvalidParameter(f"index must be an integer >= 0, got {index!r}")
    rng = np.random.default_rng([seed, FAMILY_CODE[family], int(index)])
    for draw in range(1, MAX_DRAWS + 1):
        scene = _scene_of(family, int(index), seed, rng, draw)
        if scene is not None:
            return scene
    raise InvalidParameter(f"no valid {family} scene in {MAX_DRAWS} draws (seed {seed}, index {index})")


def trajectory_of(scene: Scene) -> Trajectory:
    """The desired tip motion of a scene (a hold, the 6.2-style line, or the looped feeding line)."""
    from robot.trajectory import Hold, Line

    if scene.line is None:
        return Hold(_t(_start(scene.family)[1]))
    start, direction, length = scene.line
    if scene.family == "feeding":
        return Line(start, direction, length, scene.speed, fs.RAMP, loop=True)
    return Line(start, direction, length, scene.speed, LINE_RAMP)


def motion_of(scene: Scene) -> ObstacleMotion | None:
    """The obstacles' script (feeding: the head's spheres nod and turn), ``None`` if they stand still."""
    if scene.head is None:
        return None
    from robot.motion import ObstacleMotion, Static
    from robot.rotation import Rotation, Swing

    (nod_a, nod_f, nod_p), (turn_a, turn_f, turn_p), pivot = scene.head
    swings = (Swing(pt.TURN.axis, turn_a, turn_f, turn_p), Swing(pt.NOD.axis, nod_a, nod_f, nod_p))
    motions = tuple(Rotation(c, pivot, swings) if k in scene.moving else Static(c) for k, c in enumerate(scene.centres))
    return ObstacleMotion(motions, scene.radii, label="patient, head nodding and turning")


def on_tip_path(scene: Scene, duration: float) -> bool:
    """Whether an obstacle's surface comes within the tool's radius of the desired tip (module docstring)."""
    traj = trajectory_of(scene)
    motion = motion_of(scene)
    radii = np.asarray(scene.radii)
    times = np.arange(0.0, duration + 1e-12, PATH_SAMPLES_DT)
    static = np.asarray(scene.centres)
    for t in times:
        x_d = traj.sample(float(t))[0][:3]
        centres = static if motion is None else motion.at(float(t)).centres
        if (np.linalg.norm(centres - x_d, axis=1) - radii).min() < TOOL_RADIUS[scene.family]:
            return True
    return False
