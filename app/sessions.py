"""One visitor's sandbox: a simulation, its scene and its controls, bound to a viser target.

A :class:`Session` owns a stepping core (:class:`app.core.simcore.SimCore`), the thread that
runs it (:class:`app.sim_thread.SimThread`), the drawn scene (:class:`app.scene.SceneView`)
and the panel (:class:`app.gui.Panel`), all on one *target*: the whole server (``serve
--sessions shared``: one simulation, every tab sees and drives it) or one client (``--sessions
per-client``: each tab its own simulation, scene and controls, through viser's per-client
scene and GUI). The panel's callbacks only publish into the session's simulation thread
(:class:`app.gui.Actions`); the server's scene updater calls :meth:`Session.tick`.

The arm's tool is part of its model, so a session loads (through the server's cache of
models) the arm the initial scene needs; loading a preset whose
:class:`app.core.scenes.Setup` differs rebuilds the core and its thread with the arm that scene
needs, redraws the arm, and says so in the page.

Exports are written only to the server's export folder under server-made file names.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import viser

from app.core.scenes import MAX_GUI_OBSTACLES, SCENES, Obstacle, Scene
from app.core.settings import ServeOptions, Settings
from app.core.simcore import SimCore
from app.core.tasks import finite_tuple
from app.gui import Panel
from app.scene import SceneView
from app.scene_file_gui import SceneFileControls
from app.sim_thread import Published, SimThread
from app.wire import PAIR_HZ, PLOT_HZ
from robot import model as robot_model
from robot.errors import InvalidParameter

log = logging.getLogger("lwa4_avoid.server")

Target = viser.ViserServer | viser.ClientHandle
"""Where a session draws: the whole server (shared) or one client (per-client)."""

FRAME_HZ = 30.0
"""Scene updates per second sent to the browser."""
PANEL_HZ = 5.0
"""Status updates per second."""
VISER_CLIENT = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
"""viser's single-file client: the player of ``.viser`` recordings."""
CAMERAS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "default": ((1.05, -0.95, 0.95), (0.2, 0.0, 0.5)),
    "feeding": ((0.3, -0.95, 0.7), (0.58, 0.0, 0.3)),
}
"""Initial camera position and look-at point [m] by scene (the feeding scene from the side)."""
SESSION_MODES = ("shared", "per-client")


@dataclass(frozen=True)
class SessionOptions:
    """How visitors share the server.

    Attributes:
        mode: "shared" (one simulation for every tab) or "per-client" (one per tab).
        max_sessions: Most simulations at once in per-client mode (tabs over it are told so).
    """

    mode: str = "shared"
    max_sessions: int = 4

    def __post_init__(self) -> None:
        if self.mode not in SESSION_MODES:
            raise InvalidParameter(f"sessions must be one of {SESSION_MODES}, got {self.mode!r}")
        if self.max_sessions < 1:
            raise InvalidParameter(f"max-sessions must be >= 1, got {self.max_sessions}")


def scene_settings(settings: Settings, scene: Scene) -> Settings:
    """``settings`` with the scene's task and its own values (``Setup.settings``)."""
    return replace(settings, task=scene.task, **dict(scene.setup.settings))


def _stamp() -> str:
    return datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")


class Session:
    """One simulation with its scene and panel on ``target`` (implements :class:`app.gui.Actions`).

    Args:
        target: The server (shared mode) or one client (per-client mode).
        options: Initial scene, settings, geometry and export folder.
        robot_for: The loaded arm a scene needs (the server's cache of models).
        label: Name of the session in the status panel ("shared" or "#<client id>").
    """

    def __init__(
        self,
        target: Target,
        options: ServeOptions,
        robot_for: Callable[[Scene], robot_model.RobotModel],
        label: str = "shared",
    ) -> None:
        self.target = target
        self.options = options
        self.label = label
        self._robot_for = robot_for
        self.scene_name = options.scene
        scene = SCENES[options.scene]
        self.robot = robot_for(scene)
        self.export_dir = Path(options.export_dir).resolve()
        self._lock = threading.Lock()
        self._settings = options.settings
        self._next_uid = 1
        self._obstacles: list[tuple[int, Obstacle]] = [(self._take_uid(), ob) for ob in scene.obstacles]
        self.core = SimCore(self.robot, self._settings, self._obstacle_tuple(), setup=scene.setup)
        self.sim = SimThread(self.core)
        self.view = SceneView(target, self.robot, self._obstacle_dragged, self._target_dragged)
        self.view.set_props(scene.setup.props)
        self.view.sync_obstacles(self.obstacle_items())
        self.panel = Panel(target, self, self._settings, options.scene)
        self.scene_files = SceneFileControls(target.gui, self, self.export_dir)
        self._recording: tuple[Any, float, float, viser.ClientHandle] | None = None
        self._ticks = 0
        self._last_pub: Published | None = None
        self._last_wall = time.perf_counter()
        self.frames_sent = 0
        self.closed = False

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Session:
        self.sim.start()
        return self

    def close(self, timeout: float = 1.0) -> bool:
        """Stop the simulation; True if its thread ended within ``timeout`` [s]."""
        self.closed = True
        return self.sim.stop(timeout=timeout)

    # ------------------------------------------------------------------ settings (GUI threads)
    @property
    def settings(self) -> Settings:
        return self._settings

    def change(self, **changes: Any) -> str | None:
        """Validate and publish new settings; a refused value puts the panel back."""
        with self._lock:
            try:
                new = replace(self._settings, **changes)
            except (InvalidParameter, TypeError, ValueError) as exc:
                refused: str | None = str(exc)
                new = self._settings
            else:
                refused = None
                self._settings = new
        if refused is not None:
            self.panel.show_settings(new)
            return refused
        self.sim.set_settings(new)
        return None

    def restore_defaults(self) -> None:
        scene = SCENES[self.options.scene]  # the page's defaults are those of the scene it was started with
        with self._lock:
            self._settings = scene_settings(Settings(), scene)
            new = self._settings
        self.sim.set_settings(new)
        self.panel.show_settings(new)
        self.panel.say(None)

    def pause(self, paused: bool) -> None:
        (self.sim.pause if paused else self.sim.resume)()

    def step(self) -> None:
        self.sim.pause()
        self.sim.step(10)

    def reset(self) -> None:
        self.sim.reset()
        self.sim.resume()

    # ------------------------------------------------------------------ obstacles (GUI threads)
    def _take_uid(self) -> int:
        uid = self._next_uid
        self._next_uid += 1
        return uid

    def _obstacle_tuple(self) -> tuple[Obstacle, ...]:
        return tuple(ob for _, ob in self._obstacles)

    def obstacle_items(self) -> list[tuple[int, Obstacle]]:
        with self._lock:
            return list(self._obstacles)

    def _publish_obstacles(self) -> None:
        with self._lock:
            obs = self._obstacle_tuple()
            items = list(self._obstacles)
        self.sim.set_obstacles(obs)
        self.view.sync_obstacles(items)

    def add_obstacle(self) -> int | None:
        with self._lock:
            if len(self._obstacles) >= MAX_GUI_OBSTACLES:
                return None
            uid = self._take_uid()
            # In front of the arm, offset so that new ones do not stack exactly.
            k = len(self._obstacles)
            self._obstacles.append((uid, Obstacle((0.3, -0.25 + 0.05 * (k % 10), 0.5), 0.05)))
        self._publish_obstacles()
        return uid

    def remove_obstacle(self, uid: int) -> None:
        with self._lock:
            self._obstacles = [(u, o) for u, o in self._obstacles if u != uid]
        self._publish_obstacles()

    def edit_obstacle(self, uid: int, centre: tuple[float, float, float], radius: float) -> str | None:
        try:
            ob = Obstacle(finite_tuple(centre), float(radius))
        except InvalidParameter as exc:
            return str(exc)
        with self._lock:
            self._obstacles = [(u, ob if u == uid else o) for u, o in self._obstacles]
        self._publish_obstacles()
        return None

    def _obstacle_dragged(self, uid: int, centre: tuple[float, float, float]) -> None:
        with self._lock:
            old = dict(self._obstacles).get(uid)
        if old is None:
            return
        try:
            ob = Obstacle(finite_tuple(centre), old.radius)
        except InvalidParameter as exc:
            self.panel.say(str(exc))
            return
        with self._lock:
            self._obstacles = [(u, ob if u == uid else o) for u, o in self._obstacles]
            obs = self._obstacle_tuple()
        self.sim.set_obstacles(obs)
        self.panel.obstacle_moved(uid, ob)

    def _target_dragged(self, goal: tuple[float, float, float]) -> None:
        try:
            self.sim.set_goal(finite_tuple(goal))
        except InvalidParameter as exc:
            self.panel.say(str(exc))

    def load_scene(self, name: str) -> None:
        scene = SCENES[name]
        if scene.setup != self.core.setup:
            self._switch(name, scene)
            return
        self.scene_name = name
        with self._lock:
            self._obstacles = [(self._take_uid(), ob) for ob in scene.obstacles]
        self._publish_obstacles()
        self.panel.sync_obstacles(self.obstacle_items())
        self.change(task=scene.task)
        self.panel.show_settings(self._settings)

    def _switch(self, name: str, scene: Scene) -> None:
        """Another setup: a new core and thread with the arm the scene needs, from its start."""
        robot = self._robot_for(scene)
        with self._lock:
            self._obstacles = [(self._take_uid(), ob) for ob in scene.obstacles]
            self._settings = scene_settings(self._settings, scene)
            settings, obstacles = self._settings, self._obstacle_tuple()
        was_running, old_tool = self.sim.alive, self.robot.tool
        self.sim.stop(timeout=1.0)
        self.core = SimCore(robot, settings, obstacles, setup=scene.setup)
        self.sim = SimThread(self.core)
        self.robot, self.scene_name = robot, name
        if robot.tool != old_tool:
            self.view.set_robot(robot)
        self.view.set_props(scene.setup.props)
        self.view.sync_obstacles(self.obstacle_items())
        if was_running and not self.closed:
            self.sim.start()
        self.panel.sync_obstacles(self.obstacle_items())
        self.panel.show_settings(settings)
        note = f"the arm now carries the {robot.tool}" if robot.tool != old_tool else "another start and task path"
        self.panel.say(f"loaded {name}: {note}; the simulation was rebuilt and starts from the scene's start")

    # ------------------------------------------------------------------ export (GUI threads)
    def export_csv(self) -> Path:
        """Write the run's full-rate time series to the export folder; returns the file."""
        self.export_dir.mkdir(parents=True, exist_ok=True)
        tag = "" if self.label == "shared" else f"-{self.label.lstrip('#')}"
        path = self.export_dir / f"lwa4-run-{_stamp()}{tag}.csv"
        path.write_text(self.core.history.to_csv())
        return path

    def download_csv(self, client: viser.ClientHandle) -> None:
        path = self.export_csv()
        client.send_file_download(path.name, path.read_bytes())
        self.panel.export_note.content = f"CSV written to `{path}`"

    def record(self, seconds: float, client: viser.ClientHandle) -> None:
        """Record ``seconds`` of the scene into a ``.viser`` file that plays without the server."""
        if not isinstance(self.target, viser.ViserServer):
            self.panel.say("recording needs the shared scene: serve --sessions shared")
            return
        if self._recording is not None:
            self.panel.say("a recording is already running")
            return
        serializer = self.target.get_scene_serializer()
        now = time.perf_counter()
        self._recording = (serializer, now + seconds, now, client)
        self.panel.export_note.content = f"recording {seconds:.0f} s..."

    def _finish_recording(self) -> Path:
        assert self._recording is not None
        serializer, _, _, client = self._recording
        self._recording = None
        self.export_dir.mkdir(parents=True, exist_ok=True)
        path = self.export_dir / f"lwa4-scene-{_stamp()}.viser"
        path.write_bytes(serializer.serialize())
        player = self.export_dir / "index.html"
        if not player.exists():
            shutil.copyfile(VISER_CLIENT, player)
        self.panel.export_note.content = (
            f"Recording written to `{path}`. Play it without this server: "
            f"`python -m http.server -d {self.export_dir}` and open "
            f"`http://localhost:8000/?playbackPath={path.name}`."
        )
        try:
            client.send_file_download(path.name, path.read_bytes())
        except Exception:  # the client may have left; the file is on disk
            log.info("recording client gone; file kept at %s", path)
        return path

    # ------------------------------------------------------------------ scene updater thread
    def status_line(self) -> str:
        """This session's loop rate and real-time factor, for the page's session list."""
        st = self.sim.status
        return f"{self.label}: loop {st.loop_hz:.0f} Hz · real time ×{st.rtf:.2f}"

    def tick(self, sessions: str | None = None) -> None:
        """One scene-updater tick (at :data:`FRAME_HZ`): poses when new; pairs, status, plots at their rates.

        Args:
            sessions: The server's session list for the status panel (None: not shown).
        """
        now = time.perf_counter()
        pub = self.sim.latest
        rec = self._recording
        if rec is not None:
            rec[0].insert_sleep(now - self._last_wall)
        self._last_wall = now
        n = self._ticks
        if pub is not self._last_pub:
            uids = [u for u, _ in self.obstacle_items()]
            pairs = n % max(round(FRAME_HZ / PAIR_HZ), 1) == 0
            panel = self.panel
            self.view.update(pub, uids, bool(panel.show_capsules.value), float(panel.influence.value), pairs)
            self._last_pub = pub
            self.frames_sent += 1
        if n % max(round(FRAME_HZ / PANEL_HZ), 1) == 0:
            self.panel.update_status(pub, sessions)
        if n % max(round(FRAME_HZ / PLOT_HZ), 1) == 0:
            self.panel.plots.update(self.core.history, pub.ghost is not None)
        if rec is not None and now >= rec[1]:
            self._finish_recording()
        self._ticks = n + 1
