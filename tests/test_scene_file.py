"""Scene files: every error names its field and line and what was expected; save then load gives the scene back."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from robot import scene_file as sf
from robot.scene_file import MotionSpec, ObstacleSpec, SceneFile, SceneFileError, TaskSpec

GOOD = {
    "format": "lwa4-avoid-scene",
    "version": 1,
    "name": "two spheres and a rail",
    "robot": "lwa4",
    "q0_deg": None,
    "duration": 4.0,
    "obstacles": [
        {"shape": "sphere", "centre": [0.0, -0.06, 0.6], "radius": 0.0, "motion": None},
        {
            "shape": "sphere",
            "centre": [0.3, 0.2, 0.5],
            "radius": 0.05,
            "motion": {"kind": "sinusoid", "amplitude": [0.0, 0.05, 0.0], "frequency": 0.5},
        },
        {"shape": "capsule", "a": [0.4, -0.3, 0.2], "b": [0.4, 0.3, 0.2], "radius": 0.03},
    ],
    "task": {"kind": "line", "direction": [-1, 0, 0], "length": 0.3, "speed": 0.05, "ramp": 1.0},
    "method": {"name": "escape-velocity", "params": {"v_m": 5.0, "length_scale": 0.1}},
    "controller": {"kp": 200, "limits": "on"},
}


def text_of(doc: dict[str, object]) -> str:
    return json.dumps(doc, indent=2)


def line_of(text: str, needle: str, nth: int = 0) -> int:
    """1-based line of the ``nth`` line of ``text`` containing ``needle`` (found independently)."""
    hits = [k + 1 for k, line in enumerate(text.splitlines()) if needle in line]
    return hits[nth]


def test_a_good_file_loads_with_every_field() -> None:
    s = sf.loads(text_of(GOOD))
    assert s.name == "two spheres and a rail" and s.duration == 4.0
    assert s.obstacles[1].motion == MotionSpec("sinusoid", (("amplitude", (0.0, 0.05, 0.0)), ("frequency", 0.5)))
    assert s.obstacles[1].motion.params == (("amplitude", (0.0, 0.05, 0.0)), ("frequency", 0.5), ("phase", 0.0))
    assert s.obstacles[2] == ObstacleSpec("capsule", (0.4, -0.3, 0.2), 0.03, (0.4, 0.3, 0.2))
    assert s.task == TaskSpec("line", None, (-1.0, 0.0, 0.0), 0.3, 0.05, 1.0)
    assert dict(s.method_params) == {"v_m": 5.0, "length_scale": 0.1}
    assert dict(s.controller) == {"kp": 200.0, "limits": "on"}


def _with(path: tuple[object, ...], value: object) -> dict[str, object]:
    doc = json.loads(json.dumps(GOOD))
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


CASES = [
    # (where, value, field named, the line's needle, what was expected)
    (("format",), "other", "format", '"format"', "must be 'lwa4-avoid-scene'"),
    (("version",), 2, "version", '"version"', "must be 1 (the version this program reads)"),
    (("robot",), "ur5", "robot", '"robot"', "must be lwa4, panda, xarm7 or a path ending in .urdf"),
    (("duration",), -1, "duration", '"duration"', "must be a number in [0.001, 600] s, got -1"),
    (("obstacles", 1, "radius"), -0.1, "obstacles[1].radius", '"radius": -0.1', "must be a number in [0, 2] m"),
    (("obstacles", 0, "shape"), "box", "obstacles[0].shape", '"shape": "box"', "must be one of sphere, capsule"),
    (("obstacles", 0, "centre"), [1, 2], "obstacles[0].centre", '"centre"', "must be 3 finite numbers [m]"),
    (("obstacles", 0, "colour"), "red", "obstacles[0].colour", '"colour"', "is not a field of this object"),
    # a missing field: the line where its object opens, the one before its first field
    (("obstacles", 2, "b"), KeyError, "obstacles[2]", ('"shape": "capsule"', -1), "has no field 'b' (required)"),
    (("obstacles", 1, "motion", "kind"), "orbit", "obstacles[1].motion.kind", '"kind": "orbit"', "must be one of"),
    (("obstacles", 1, "motion", "frequency"), True, "obstacles[1].motion.frequency", '"frequency"', "a number in"),
    (("task", "kind"), "spiral", "task.kind", '"kind": "spiral"', "must be one of line, loop, waypoints, hold"),
    (("task", "direction"), [0, 0, 0], "task.direction", '"direction"', "must be a non-zero vector"),
    (("task",), KeyError, "", ('"format"', -1), "has no field 'task' (required)"),
    (("method", "name"), "magic", "method.name", '"name": "magic"', "must be one of"),
    (("method", "params", "gain"), 1.0, "method.params.gain", '"gain"', "must be one of length_scale, v_m"),
    (("method", "params", "v_m"), 1e6, "method.params", '"params"', "v_m"),
    (("controller", "kq"), 3, "controller.kq", '"kq"', "must be one of kp, kv, kn"),
    (("controller", "limits"), "maybe", "controller", '"controller"', "limits"),
]


@pytest.mark.parametrize(("path", "value", "field", "needle", "expected"), CASES, ids=[c[2] or c[4] for c in CASES])
def test_every_error_names_its_field_its_line_and_what_was_expected(
    path: tuple[object, ...], value: object, field: str, needle: str | tuple[str, int], expected: str
) -> None:
    text = text_of(_with(path, value))
    with pytest.raises(SceneFileError) as info:
        sf.loads(text, "s.json")
    msg = str(info.value)
    needle, offset = needle if isinstance(needle, tuple) else (needle, 0)
    assert msg.startswith(f"s.json, line {line_of(text, needle) + offset}: {field}"), msg
    assert expected in msg, msg


def test_waypoints_need_points_and_bad_json_gives_line_and_column() -> None:
    text = text_of(_with(("task",), {"kind": "waypoints", "points": []}))
    with pytest.raises(SceneFileError, match=r"line \d+: task.points must be a non-empty list of points"):
        sf.loads(text)
    bad = text_of(GOOD).replace('"duration": 4.0,', '"duration": 4.0,,')
    with pytest.raises(SceneFileError, match=re.escape(f"line {line_of(bad, '4.0,,')} column")):
        sf.loads(bad)
    with pytest.raises(SceneFileError, match="cannot read the scene file"):
        sf.load("/nonexistent/scene.json")


SCENES = [
    SceneFile(),
    sf.loads(text_of(GOOD)),
    SceneFile(
        name="every motion and task",
        robot="panda",
        q0_deg=(0.0, -45.0, 0.0, -135.0, 0.0, 90.0, 45.0),
        duration=2.5,
        obstacles=(
            ObstacleSpec(
                "sphere", (0.5, 0.0, 0.5), 0.1, None, MotionSpec("step", (("displacement", (0.0, 0.1, 0.0)),))
            ),
            ObstacleSpec(
                "sphere", (0.5, 0.2, 0.5), 0.1, None, MotionSpec("approach", (("end", (0.3, 0.2, 0.5)), ("speed", 0.1)))
            ),
            ObstacleSpec("capsule", (0.0, 0.4, 0.0), 0.02, (0.0, 0.4, 1.0), MotionSpec("static")),
        ),
        task=TaskSpec("waypoints", (0.3, 0.0, 0.5), points=((0.3, 0.1, 0.5), (0.2, 0.1, 0.5)), orientation="level"),
        method="reciprocal",
        method_params=(("gain", 0.01),),
        controller=(("limits", "on"), ("kn", 100.0)),
    ),
    SceneFile(task=TaskSpec("hold", (0.4, 0.0, 0.7), orientation="pose")),
    SceneFile(task=TaskSpec("loop", direction=(0.0, 1.0, 0.0), length=0.2)),
]


@pytest.mark.parametrize("scene", SCENES, ids=[s.name + s.task.kind for s in SCENES])
def test_save_then_load_gives_the_scene_back(scene: SceneFile, tmp_path: Path) -> None:
    path = sf.save(scene, tmp_path / "scene.json")
    assert sf.load(path) == scene
    assert sf.loads(sf.dumps(sf.load(path))) == scene
    assert not list(tmp_path.glob(".*.tmp"))  # written whole, the temporary renamed


def test_a_scene_that_could_not_be_read_back_is_not_written(tmp_path: Path) -> None:
    bad = SceneFile(obstacles=(ObstacleSpec("sphere", (9.0, 0.0, 0.0), 0.1),))  # outside +-5 m
    with pytest.raises(SceneFileError, match=r"obstacles\[0\].centre must be 3 finite numbers"):
        sf.save(bad, tmp_path / "bad.json")
    assert not (tmp_path / "bad.json").exists()


# ---------------------------------------------------------------------------- the page's save and load
@pytest.fixture(scope="module")
def page(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    from app.core.settings import ServeOptions, Settings
    from app.server import App

    exports = tmp_path_factory.mktemp("exports")
    a = App(ServeOptions(port=0, scene="paper-6.2", export_dir=str(exports), settings=Settings(task="loop")))
    yield a, exports
    assert a.close(timeout=1.0)


def test_a_scene_saved_from_the_page_loads_back_to_the_same_scene(page) -> None:  # type: ignore[no-untyped-def]
    from app.scene_file_gui import SceneFileControls

    app, exports = page
    s = app.session
    controls = SceneFileControls(app.server.gui, s, exports)
    uid = s.add_obstacle()
    assert uid is not None
    s.edit_obstacle(uid, (0.3, 0.25, 0.55), 0.07)
    s.change(v_m=3.5, kp=150.0, task_speed=0.08)
    before = [(ob.centre, ob.radius) for _, ob in s.obstacle_items()]
    settings = s.settings
    controls.name.value = "../../etc/My Scene!"  # a path in the name is dropped: the export folder only
    path = controls.save()
    assert path is not None and path == exports.resolve() / "My_Scene.json" and path.is_file()
    assert "My_Scene.json" in controls.files.options
    saved = sf.load(path)
    assert [(o.a, o.radius) for o in saved.obstacles] == before
    # change the page, then load the file back: the obstacles and settings are the saved ones
    s.edit_obstacle(uid, (-0.3, 0.0, 0.3), 0.01)
    s.change(v_m=9.0, kp=300.0, task_speed=0.2)
    assert controls.load("My_Scene.json")
    assert [(ob.centre, ob.radius) for _, ob in s.obstacle_items()] == before
    after = s.settings
    for name in ("v_m", "length_scale", "kp", "kv", "kn", "damping", "task_speed", "method", "limit_avoidance", "task"):
        assert getattr(after, name) == getattr(settings, name), name
    assert sf.loads(sf.dumps(saved)) == saved


def test_a_bad_or_unlisted_file_changes_nothing_on_the_page(page) -> None:  # type: ignore[no-untyped-def]
    from app.scene_file_gui import SceneFileControls

    app, exports = page
    s = app.session
    controls = SceneFileControls(app.server.gui, s, exports)
    before = [(ob.centre, ob.radius) for _, ob in s.obstacle_items()]
    doc = json.loads(text_of(GOOD))
    doc["obstacles"][1]["radius"] = -1
    (exports / "broken.json").write_text(json.dumps(doc))
    assert not controls.load("broken.json")
    assert not controls.load("/etc/passwd")  # not listed from the export folder
    assert [(ob.centre, ob.radius) for _, ob in s.obstacle_items()] == before
