"""Scene files on the page: ``serve --scene PATH.json``, and saving / loading the current scene.

* :func:`page_scene` turns a :class:`robot.scene_file.SceneFile` into the page's
  :class:`app.core.scenes.Scene` (capsules as chains of spheres, scripted motions kept, the
  escape velocity's parameters, the gains and the task speed as the scene's own settings);
  :func:`scene_value` is the ``--scene`` flag's type: a preset's name, or a ``.json`` file,
  checked and added to ``SCENES`` under its path. ``serve --scene FILE`` takes the method and
  the limit avoidance from its own flags (``--method``, ``--limit-avoidance``); loading a file
  on the page (:class:`SceneFileControls`) sets them from the file.
* :func:`file_scene` is the other way: the page's current obstacles (where they are now),
  task and settings as a scene file.
* :class:`SceneFileControls` adds a "Scene file" folder to a session's panel: *Save scene*
  writes ``<name>.json`` into the server's export folder (the name is made safe: letters,
  digits, ``-`` and ``_``), *Load scene file* reads a file listed from that folder only, never
  a client-chosen path. A bad file changes nothing: the page says why.

Light to import (``serve --help`` uses :func:`scene_value`): viser is only ever handed in.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

import numpy as np

from app.core.scenes import SCENES, Obstacle, Scene, Setup
from robot import scene_file as sf
from robot.errors import InvalidParameter

SAFE_NAME = re.compile(r"[^A-Za-z0-9_-]+")
PAGE_TASKS = {"line": "line", "loop": "loop", "hold": "hold"}
"""Scene-file tasks the page runs (waypoints run with ``lwa4-avoid run scene``)."""


def page_scene(scene: sf.SceneFile) -> Scene:
    """The page's scene of a scene file.

    Raises:
        InvalidParameter: a task or orientation the page does not run (waypoints, ``pose``),
            a line with another direction or length but no start, an obstacle the page cannot
            hold.
    """
    from robot import api
    from robot.scene_file import TaskSpec

    t = scene.task
    if t.kind not in PAGE_TASKS:
        raise InvalidParameter(f"task.kind {t.kind!r}: the page runs line, loop and hold; use `lwa4-avoid run scene`")
    if t.orientation not in ("none", "level"):
        raise InvalidParameter(f"task.orientation {t.orientation!r}: the page holds none or level")
    default = TaskSpec()
    path = None
    if t.kind in ("line", "loop"):
        if t.start is None and (t.direction, t.length) != (default.direction, default.length):
            raise InvalidParameter("task.start: the page needs the start of a line that is not the default one")
        if t.start is not None:
            d = np.asarray(t.direction) / np.linalg.norm(t.direction)
            end = np.asarray(t.start) + t.length * d
            path = (t.start, (float(end[0]), float(end[1]), float(end[2])))
    obstacles = []
    for k, o in enumerate(scene.obstacles):
        centre = np.asarray(o.a) if o.b is None else (np.asarray(o.a) + np.asarray(o.b)) / 2
        for i, (p, r) in enumerate(api.sphere_chain(o)):
            motion = None if o.motion is None or o.motion.kind == "static" else api._motion_of(o.motion, p, centre)
            label = f"{o.shape}_{k + 1}" + (f".{i}" if o.shape == "capsule" else "")
            obstacles.append(Obstacle((float(p[0]), float(p[1]), float(p[2])), r, motion, label))
    params = dict(scene.method_params)
    ctrl = dict(scene.controller)
    settings = [("task_speed", t.speed)] + [(k, params[k]) for k in ("v_m", "length_scale") if k in params]
    settings += [(k, float(ctrl[k])) for k in ("kp", "kv", "kn", "damping") if k in ctrl]
    setup = Setup(
        q0_deg=scene.q0_deg,
        path=path,
        orientation="level" if t.orientation == "level" else "none",
        settings=tuple(settings),
    )
    return Scene(f"file: {scene.name}", tuple(obstacles), PAGE_TASKS[t.kind], setup)  # type: ignore[arg-type]


def scene_value(text: str) -> str:
    """``--scene``: a preset's name, or a scene file (checked, converted, added to ``SCENES``)."""
    if text in SCENES:
        return text
    if not text.endswith(".json"):
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(sorted(SCENES))} or a PATH.json, got {text!r}")
    try:
        SCENES[text] = page_scene(sf.load(text))
    except InvalidParameter as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def file_scene(name: str, robot: str, obstacles: list[Obstacle], task: str, settings: Any) -> sf.SceneFile:
    """The page's current scene as a scene file: the obstacles where they are now (static),
    the task (``target`` is saved as ``hold``), the method, its escape-velocity parameters and
    the gains."""
    from robot.scene_file import ObstacleSpec, TaskSpec

    kind = task if task in PAGE_TASKS else "hold"
    method_params = (("v_m", float(settings.v_m)), ("length_scale", float(settings.length_scale)))
    return sf.SceneFile(
        name=name,
        robot=robot,
        obstacles=tuple(ObstacleSpec("sphere", tuple(map(float, o.centre)), float(o.radius)) for o in obstacles),  # type: ignore[arg-type]
        task=TaskSpec(kind, speed=float(settings.task_speed)),
        method=str(settings.method),
        method_params=method_params if settings.method == "escape-velocity" else (),
        controller=(
            ("kp", float(settings.kp)),
            ("kv", float(settings.kv)),
            ("kn", float(settings.kn)),
            ("damping", float(settings.damping)),
            ("limits", str(settings.limit_avoidance)),
        ),
    )


def safe_file(export_dir: Path, name: str) -> Path:
    """``export_dir/<name>.json`` with ``name`` reduced to letters, digits, ``-`` and ``_``.

    Raises:
        InvalidParameter: nothing is left of the name.
    """
    stem = SAFE_NAME.sub("_", Path(str(name)).name.removesuffix(".json")).strip("_")[:80]
    if not stem:
        raise InvalidParameter(f"scene file name {name!r}: use letters, digits, - and _")
    return export_dir.resolve() / f"{stem}.json"


def listed(export_dir: Path) -> tuple[str, ...]:
    """The scene files in the export folder (names only)."""
    return tuple(sorted(p.name for p in export_dir.glob("*.json") if p.is_file())) or ("none",)


class SceneFileControls:
    """The "Scene file" folder of one session's panel (save, list, load; export folder only).

    Args:
        gui: The session target's ``gui`` (server or client).
        session: The :class:`app.sessions.Session` (its obstacles, settings, robot, panel).
        export_dir: The server's export folder.
    """

    def __init__(self, gui: Any, session: Any, export_dir: Path) -> None:
        self.session, self.export_dir = session, Path(export_dir).resolve()
        with gui.add_folder("Scene file", expand_by_default=False):
            self.name = gui.add_text("file name", initial_value="my-scene")
            gui.add_button("Save scene").on_click(lambda _: self.save())
            self.files = gui.add_dropdown("saved scenes", listed(self.export_dir))
            gui.add_button("Load scene file").on_click(lambda _: self.load(str(self.files.value)))

    def save(self) -> Path | None:
        """Write the current scene; say where (or why not)."""
        s = self.session
        try:
            path = safe_file(self.export_dir, str(self.name.value))
            scene = file_scene(
                path.stem, s.robot.arm, [ob for _, ob in s.obstacle_items()], s.settings.task, s.settings
            )
            sf.save(scene, path)
        except InvalidParameter as exc:
            s.panel.say(f"scene not saved: {exc}")
            return None
        self.files.options = listed(self.export_dir)
        s.panel.say(f"scene saved to {path}")
        return path

    def load(self, name: str) -> bool:
        """Load a listed file; on any error nothing changes and the page says why."""
        s = self.session
        if name not in listed(self.export_dir) or name == "none":
            s.panel.say(f"no scene file {name!r} in the export folder")
            return False
        path = self.export_dir / name
        try:
            scene = sf.load(path)
            if scene.robot != s.robot.arm:
                raise InvalidParameter(f"robot: the file is for {scene.robot}, the page runs {s.robot.arm}")
            page = page_scene(scene)
        except InvalidParameter as exc:
            s.panel.say(f"scene not loaded: {exc}")
            return False
        key = f"file:{path.stem}"
        SCENES[key] = page
        s.load_scene(key)
        ctrl = dict(scene.controller)
        s.change(method=scene.method, **({"limit_avoidance": ctrl["limits"]} if "limits" in ctrl else {}))
        s.panel.show_settings(s.settings)
        s.panel.say(f"loaded {name} from the export folder")
        return True
