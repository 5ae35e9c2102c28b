"""Scene files: a versioned JSON of obstacles, task and method, loaded whole or not at all.

The format (``docs/SCENES.md`` documents every field)::

    {"format": "lwa4-avoid-scene", "version": 1, "name": "...", "robot": "lwa4",
     "q0_deg": null, "duration": 10.0,
     "obstacles": [{"shape": "sphere", "centre": [x, y, z], "radius": r, "motion": null},
                   {"shape": "capsule", "a": [x, y, z], "b": [x, y, z], "radius": r}],
     "task": {"kind": "line", "start": null, "direction": [-1, 0, 0], "length": 0.4,
              "speed": 0.06, "ramp": 1.0, "orientation": "none"},
     "method": {"name": "escape-velocity", "params": {"v_m": 20, "length_scale": 1}},
     "controller": {"kp": 200, "kv": 200, "kn": 170, "limits": "off"}}

:func:`loads` checks every field and raises :class:`SceneFileError` (an
:class:`~robot.errors.InvalidParameter`) naming the field (``obstacles[1].radius``), the
line of the object it sits in and what was expected; it returns a new :class:`SceneFile` only
once everything is valid. :func:`dumps` / :func:`save` write the same format back
(``loads(dumps(s)) == s``). Numpy and the standard library only: the page and ``--help`` can
read a file without loading a model.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from json import scanner
from pathlib import Path
from typing import Any

from robot.errors import InvalidParameter

FORMAT = "lwa4-avoid-scene"
VERSION = 1
"""The format version this module reads and writes."""
SHAPES = ("sphere", "capsule")
MOTIONS = ("static", "step", "approach", "sinusoid")
"""Scripted obstacle motions (:mod:`robot.motion`): ``step`` (a displacement at a time),
``approach`` (constant speed from the centre to an end point), ``sinusoid`` (about the centre)."""
TASKS = ("line", "loop", "waypoints", "hold")
ORIENTATIONS = ("none", "level", "pose")
CONTROLLER_FIELDS = ("kp", "kv", "kn", "damping", "compensation", "limits")
COORDINATE = 5.0
"""Largest absolute coordinate of a point [m]."""
Vec = tuple[float, float, float]


class SceneFileError(InvalidParameter):
    """A scene file that cannot be loaded; the message names the field, its line and what was expected."""


@dataclass(frozen=True)
class MotionSpec:
    """A scripted motion of an obstacle's centre.

    Attributes:
        kind: One of ``MOTIONS``.
        params: ``step``: ``displacement`` [m], ``t0`` [s]; ``approach``: ``end`` [m],
            ``speed`` [m/s]; ``sinusoid``: ``amplitude`` [m], ``frequency`` [Hz], ``phase`` [rad].
    """

    kind: str = "static"
    params: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:  # key order, defaults filled: as loads() reads it
        defaults = {"step": {"t0": 0.0}, "sinusoid": {"phase": 0.0}}.get(self.kind, {})
        object.__setattr__(self, "params", tuple(sorted({**defaults, **dict(self.params)}.items())))


@dataclass(frozen=True)
class ObstacleSpec:
    """A sphere (``b`` None) or a capsule from ``a`` to ``b``, radius [m], optional motion."""

    shape: str
    a: Vec
    radius: float
    b: Vec | None = None
    motion: MotionSpec | None = None


@dataclass(frozen=True)
class TaskSpec:
    """The tip's task.

    Attributes:
        kind: ``line`` / ``loop`` (back and forth) from ``start`` along ``direction`` for
            ``length``; ``waypoints`` (straight lines through ``points`` in turn); ``hold``
            (``start``, held).
        start: Start point [m]; None: the tip at q0.
        direction: Line direction (normalised by the line).
        length: Line length [m].
        speed: Cruise speed [m/s].
        ramp: Acceleration time of each line [s].
        points: Waypoints after the start [m].
        orientation: ``none``, ``level`` (the tool's z axis kept vertical) or ``pose`` (the
            start's orientation held).
    """

    kind: str = "line"
    start: Vec | None = None
    direction: Vec = (-1.0, 0.0, 0.0)
    length: float = 0.4
    speed: float = 0.06
    ramp: float = 1.0
    points: tuple[Vec, ...] = ()
    orientation: str = "none"


@dataclass(frozen=True)
class SceneFile:
    """Everything a scene file holds (see the module docstring)."""

    name: str = "scene"
    robot: str = "lwa4"
    q0_deg: tuple[float, ...] | None = None
    duration: float = 10.0
    obstacles: tuple[ObstacleSpec, ...] = ()
    task: TaskSpec = field(default_factory=TaskSpec)
    method: str = "escape-velocity"
    method_params: tuple[tuple[str, float], ...] = (("length_scale", 1.0), ("v_m", 20.0))
    controller: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:  # parameters in key order, as loads() reads them
        object.__setattr__(self, "method_params", tuple(sorted(self.method_params)))
        object.__setattr__(self, "controller", tuple(sorted(self.controller)))


# --------------------------------------------------------------------------- parsing with lines
class _Obj(dict):  # type: ignore[type-arg]
    """A JSON object that remembers the line it starts on and where each key is."""

    line: int = 0
    key_lines: dict[str, int]


def _decoder(text: str) -> json.JSONDecoder:
    dec = json.JSONDecoder()
    parse_object = dec.parse_object

    def hook(s_and_end: tuple[str, int], *args: Any) -> tuple[Any, int]:
        s, start = s_and_end
        pairs, end = parse_object(s_and_end, *args)
        obj = _Obj(pairs)
        obj.line = s.count("\n", 0, start) + 1
        obj.key_lines = {}
        for key in obj:
            at = s.find(json.dumps(key), start, end)
            obj.key_lines[key] = s.count("\n", 0, at) + 1 if at >= 0 else obj.line
        return obj, end

    dec.parse_object = hook  # type: ignore[assignment]
    dec.scan_once = scanner.py_make_scanner(dec)  # the Python scanner calls parse_object
    return dec


class _Reader:
    """Typed reads of one object's fields; every error names the field path and its line."""

    def __init__(self, obj: Mapping[str, Any], path: str, source: str) -> None:
        if not isinstance(obj, dict):
            raise SceneFileError(f"{source}: {path or 'the file'} must be a JSON object, got {type(obj).__name__}")
        self.obj, self.path, self.source = obj, path, source
        self.seen: set[str] = set()

    def where(self, key: str | None = None) -> str:
        line = getattr(self.obj, "line", 0)
        if key is not None:
            line = getattr(self.obj, "key_lines", {}).get(key, line)
        name = f"{self.path}.{key}" if self.path and key else (key or self.path)
        return f"{self.source}, line {line}: {name}"

    def fail(self, key: str | None, expected: str, got: object = None) -> SceneFileError:
        return SceneFileError(f"{self.where(key)} must be {expected}" + ("" if got is None else f", got {got!r}"))

    def get(self, key: str, default: Any = ..., required: bool = False) -> Any:
        self.seen.add(key)
        if key not in self.obj:
            if required or default is ...:
                raise SceneFileError(f"{self.where()} has no field {key!r} (required)")
            return default
        return self.obj[key]

    def number(self, key: str, lo: float, hi: float, default: Any = ..., unit: str = "") -> float:
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not lo <= v <= hi:
            raise self.fail(key, f"a number in [{lo:g}, {hi:g}]{' ' + unit if unit else ''}", v)
        return float(v)

    def choice(self, key: str, options: Sequence[str], default: Any = ...) -> str:
        v = self.get(key, default)
        if v not in options:
            raise self.fail(key, f"one of {', '.join(options)}", v)
        return str(v)

    def point(self, key: str, default: Any = ..., allow_null: bool = False) -> Vec | None:
        v = self.get(key, default)
        if v is None and allow_null:
            return None
        return _point(v, self, key)

    def done(self) -> None:
        extra = sorted(set(self.obj) - self.seen)
        if extra:
            raise SceneFileError(f"{self.where(extra[0])} is not a field of this object (unknown)")


def _point(v: object, r: _Reader, key: str) -> Vec:
    ok = isinstance(v, list) and len(v) == 3
    ok = ok and all(not isinstance(x, bool) and isinstance(x, int | float) and math.isfinite(x) for x in v)  # type: ignore[union-attr]
    if not ok or any(abs(x) > COORDINATE for x in v):  # type: ignore[union-attr]
        raise r.fail(key, f"3 finite numbers [m] within +-{COORDINATE:g}", v)
    return (float(v[0]), float(v[1]), float(v[2]))  # type: ignore[index]


def _motion(obj: object, path: str, source: str) -> MotionSpec | None:
    if obj is None:
        return None
    r = _Reader(obj, path, source)  # type: ignore[arg-type]
    kind = r.choice("kind", MOTIONS)
    params: list[tuple[str, Any]] = []
    if kind == "step":
        params = [("displacement", r.point("displacement")), ("t0", r.number("t0", 0.0, 1e4, 0.0, "s"))]
    elif kind == "approach":
        params = [("end", r.point("end")), ("speed", r.number("speed", 1e-6, 10.0, unit="m/s"))]
    elif kind == "sinusoid":
        params = [
            ("amplitude", r.point("amplitude")),
            ("frequency", r.number("frequency", 0.0, 100.0, unit="Hz")),
            ("phase", r.number("phase", -1e3, 1e3, 0.0, "rad")),
        ]
    r.done()
    return MotionSpec(kind, tuple(params))  # sorted by MotionSpec


def _obstacle(obj: object, path: str, source: str) -> ObstacleSpec:
    r = _Reader(obj, path, source)  # type: ignore[arg-type]
    shape = r.choice("shape", SHAPES)
    radius = r.number("radius", 0.0, 2.0, unit="m")
    if shape == "sphere":
        a, b = r.point("centre"), None
    else:
        a, b = r.point("a"), r.point("b")
    motion = _motion(r.get("motion", None), f"{path}.motion", source)
    r.done()
    assert a is not None
    return ObstacleSpec(shape, a, radius, b, motion)


def _task(obj: object, source: str) -> TaskSpec:
    r = _Reader(obj, "task", source)  # type: ignore[arg-type]
    kind = r.choice("kind", TASKS)
    start = r.point("start", None, allow_null=True)
    d = TaskSpec()
    direction, length, points = d.direction, d.length, ()
    if kind in ("line", "loop"):
        direction = r.point("direction", d.direction) or d.direction
        if math.hypot(*direction) < 1e-9:
            raise r.fail("direction", "a non-zero vector", list(direction))
        length = r.number("length", 0.0, 2.0, d.length, "m")
    if kind == "waypoints":
        raw = r.get("points", required=True)
        if not isinstance(raw, list) or not raw:
            raise r.fail("points", "a non-empty list of points [m]", raw)
        points = tuple(_point(p, r, f"points[{i}]") for i, p in enumerate(raw))
    speed = r.number("speed", 1e-6, 2.0, d.speed, "m/s") if kind != "hold" else d.speed
    ramp = r.number("ramp", 0.0, 60.0, d.ramp, "s") if kind != "hold" else d.ramp
    orientation = r.choice("orientation", ORIENTATIONS, "none")
    r.done()
    return TaskSpec(kind, start, direction, length, speed, ramp, points, orientation)


def loads(text: str, source: str = "<scene>") -> SceneFile:
    """Parse and check a scene file's text; nothing is returned unless all of it is valid.

    Raises:
        SceneFileError: bad JSON (its line and column), a missing, unknown or bad field (its
            path, the line of its object and what was expected), another format or version.
    """
    try:
        root = _decoder(text).decode(text)
    except json.JSONDecodeError as exc:
        raise SceneFileError(f"{source}, line {exc.lineno} column {exc.colno}: not valid JSON: {exc.msg}") from None
    r = _Reader(root, "", source)
    if r.get("format", required=True) != FORMAT:
        raise r.fail("format", repr(FORMAT), root.get("format"))
    version = r.get("version", required=True)
    if version != VERSION:
        raise r.fail("version", f"{VERSION} (the version this program reads)", version)
    name = r.get("name", "scene")
    if not isinstance(name, str) or not 0 < len(name) <= 200:
        raise r.fail("name", "a string of 1 to 200 characters", name)
    robot = r.get("robot", "lwa4")
    if not isinstance(robot, str) or not (robot in ("lwa4", "panda", "xarm7") or robot.endswith(".urdf")):
        raise r.fail("robot", "lwa4, panda, xarm7 or a path ending in .urdf", robot)
    q0 = r.get("q0_deg", None)
    if q0 is not None and not (
        isinstance(q0, list) and 0 < len(q0) <= 20 and all(isinstance(x, int | float) and math.isfinite(x) for x in q0)
    ):
        raise r.fail("q0_deg", "null or a list of joint angles [deg]", q0)
    duration = r.number("duration", 1e-3, 600.0, 10.0, "s")
    raw_obs = r.get("obstacles", [])
    if not isinstance(raw_obs, list) or len(raw_obs) > 200:
        raise r.fail("obstacles", "a list of at most 200 obstacles", type(raw_obs).__name__)
    obstacles = tuple(_obstacle(o, f"obstacles[{i}]", source) for i, o in enumerate(raw_obs))
    task = _task(r.get("task", required=True), source)
    method, method_params = _method(r.get("method", required=True), source)
    controller = _controller(r.get("controller", {}), source)
    r.done()
    return SceneFile(
        name,
        robot,
        None if q0 is None else tuple(float(x) for x in q0),
        duration,
        obstacles,
        task,
        method,
        method_params,
        controller,
    )


def _method(obj: object, source: str) -> tuple[str, tuple[tuple[str, float], ...]]:
    from robot.objectives import METHODS

    r = _Reader(obj, "method", source)  # type: ignore[arg-type]
    name = r.choice("name", tuple(METHODS))
    raw = r.get("params", {})
    pr = _Reader(raw, "method.params", source)
    cls = METHODS[name]
    fields = sorted(f.name for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_"))
    params = tuple((k, pr.number(k, -1e9, 1e9)) for k in sorted(raw) if k in fields)
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise pr.fail(unknown[0], f"one of {', '.join(fields)} (the parameters of {name})", unknown[0])
    try:
        cls(**dict(params))
    except InvalidParameter as exc:
        raise SceneFileError(f"{pr.where()}: {exc}") from None
    r.done()
    return name, params


def _controller(obj: object, source: str) -> tuple[tuple[str, Any], ...]:
    from robot import controller as ctl

    r = _Reader(obj, "controller", source)  # type: ignore[arg-type]
    out: list[tuple[str, Any]] = []
    for key in sorted(r.obj):
        if key not in CONTROLLER_FIELDS:
            raise r.fail(key, f"one of {', '.join(CONTROLLER_FIELDS)} (unknown field)", key)
        v = r.get(key)
        out.append((key, v if isinstance(v, str) else r.number(key, -1e9, 1e9)))
    try:
        ctl.ControllerParams(**dict(out))
    except (InvalidParameter, TypeError) as exc:
        raise SceneFileError(f"{r.where()}: {exc}") from None
    return tuple(out)


def load(path: str | Path) -> SceneFile:
    """Read and check a scene file (see :func:`loads`).

    Raises:
        SceneFileError: no such file, or its content is not a valid scene.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneFileError(f"{p}: cannot read the scene file: {exc}") from None
    return loads(text, str(p))


# --------------------------------------------------------------------------- writing
def to_dict(scene: SceneFile) -> dict[str, Any]:
    """The scene as the JSON object :func:`loads` reads."""

    def motion(m: MotionSpec | None) -> dict[str, Any] | None:
        return (
            None if m is None else {"kind": m.kind, **{k: list(v) if isinstance(v, tuple) else v for k, v in m.params}}
        )

    obstacles = []
    for o in scene.obstacles:
        ends = {"centre": list(o.a)} if o.shape == "sphere" else {"a": list(o.a), "b": list(o.b or o.a)}
        obstacles.append({"shape": o.shape, **ends, "radius": o.radius, "motion": motion(o.motion)})
    t = scene.task
    task: dict[str, Any] = {"kind": t.kind, "start": None if t.start is None else list(t.start)}
    if t.kind in ("line", "loop"):
        task.update(direction=list(t.direction), length=t.length)
    if t.kind == "waypoints":
        task["points"] = [list(p) for p in t.points]
    if t.kind != "hold":
        task.update(speed=t.speed, ramp=t.ramp)
    task["orientation"] = t.orientation
    return {
        "format": FORMAT,
        "version": VERSION,
        "name": scene.name,
        "robot": scene.robot,
        "q0_deg": None if scene.q0_deg is None else list(scene.q0_deg),
        "duration": scene.duration,
        "obstacles": obstacles,
        "task": task,
        "method": {"name": scene.method, "params": dict(scene.method_params)},
        "controller": dict(scene.controller),
    }


def dumps(scene: SceneFile) -> str:
    """The scene file's text (indented JSON)."""
    return json.dumps(to_dict(scene), indent=2) + "\n"


def save(scene: SceneFile, path: str | Path) -> Path:
    """Write the scene to ``path`` (whole: a temporary file, then renamed) and return the path."""
    p = Path(path)
    loads(dumps(scene), str(p))  # never write what could not be read back
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(dumps(scene), encoding="utf-8")
    tmp.replace(p)
    return p
