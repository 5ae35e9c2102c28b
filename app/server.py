"""``lwa4-avoid serve``: the interactive viser server.

The server is a user of the stepping core (:mod:`app.core`), not its owner. One
:class:`App` holds the viser server, its sessions (:mod:`app.sessions`: each a simulation
thread, a drawn scene and a panel) and one scene updater thread that ticks every session at
~30 Hz (poses when new, the status at 5 Hz, the plots at :data:`app.wire.PLOT_HZ`).

``--sessions shared`` (the default): one session on the whole server; one person drives,
every tab watches the same simulation. ``--sessions per-client``: each tab gets its own
session on its own viser client (per-client scene and GUI), at most ``--max-sessions`` at once
(a tab over the cap is told so in the page and gets no simulation); a session's thread stops
and the session is dropped when its tab closes. All sessions share this one process (and its
GIL): ``--max-sessions`` defaults to the number measured to run at real time together here
(``python -m app.server_bench --capacity``; docs/PERFORMANCE.md).

``--headless-steps N`` runs the same core N steps without a server and prints a JSON summary
as its last line; with ``--fail-on`` it exits with status 1 naming each criterion the run
broke (:mod:`app.headless`). The headless path imports neither viser nor the scene's mesh
libraries (they load only when the page is served), so a fresh process reaches its first step
sooner. The flags are defined in :mod:`app.core.serve_args`.

Security: the server binds 127.0.0.1 unless ``--host`` says otherwise (the page has no
authentication); exports are written only to ``--export-dir`` under server-made file names,
and no page action reads or writes a path chosen by a client.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING

from app.core.ranges import RANGES
from app.core.scenes import SCENES, Scene
from app.core.settings import ServeOptions, Settings
from app.headless import parse_fail_on, run_headless, verdict
from robot import model as robot_model
from robot.errors import InvalidParameter

if TYPE_CHECKING:
    import viser

    from app.sessions import Session, SessionOptions

log = logging.getLogger("lwa4_avoid.server")

FULL_MESSAGE = (
    "**This server is full.** It runs at most {n} simulations at once, one per open tab, and all "
    "are in use. Close another tab of this page, or reload this one in a minute."
)
"""What a tab over ``--max-sessions`` reads in the page."""


class App:
    """The running server: viser, its sessions and the scene updater.

    Args:
        options: Host, port, initial scene, export folder and settings.
        robot: Loaded full model (loaded here if None).
        sessions: Shared or per-client sessions, and their cap (default: shared).
    """

    def __init__(
        self,
        options: ServeOptions,
        robot: robot_model.RobotModel | None = None,
        sessions: SessionOptions | None = None,
    ) -> None:
        import viser

        from app.sessions import CAMERAS, Session, SessionOptions

        self.options = options
        self.session_options = sessions or SessionOptions()
        self._robots: dict[str, robot_model.RobotModel] = {} if robot is None else {robot.tool: robot}
        self._robots_lock = threading.Lock()
        self.export_dir = Path(options.export_dir).resolve()
        self.server = viser.ViserServer(host=options.host, port=options.port, label="lwa4-avoid", verbose=False)
        self.camera = CAMERAS.get(options.scene, CAMERAS["default"])
        self.server.initial_camera.position, self.server.initial_camera.look_at = self.camera
        self._lock = threading.Lock()
        self._sessions: dict[int, Session] = {}
        self._pending = 0
        """Per-client sessions being built (their places reserved under the cap)."""
        self.refused = 0
        """Tabs turned away because every session was in use (per-client mode)."""
        self._stop = threading.Event()
        self._started = False
        self.shared: Session | None = None
        if self.per_client:
            self.server.on_client_connect(self._client_connected)
            self.server.on_client_disconnect(self._client_left)
        else:
            self.shared = Session(self.server, options, self._robot_for)
            self._sessions[0] = self.shared
        self._updater = threading.Thread(target=self._scene_loop, name="lwa4-scene", daemon=True)

    @property
    def per_client(self) -> bool:
        return self.session_options.mode == "per-client"

    @property
    def session(self) -> Session:
        """The shared session (shared mode only)."""
        if self.shared is None:
            raise InvalidParameter("sessions is per-client: there is no shared session (see sessions())")
        return self.shared

    def sessions(self) -> list[Session]:
        """The sessions running now (a copy)."""
        with self._lock:
            return list(self._sessions.values())

    def _robot_for(self, scene: Scene) -> robot_model.RobotModel:
        """The arm with the tool ``scene`` needs, loaded once per tool (sessions only read it)."""
        tool = scene.setup.tool
        with self._robots_lock:
            if tool not in self._robots:
                self._robots[tool] = robot_model.load(geometry=self.options.geometry, tool=tool)
            return self._robots[tool]

    # ------------------------------------------------------------------ per-client sessions (viser threads)
    def _client_connected(self, client: viser.ClientHandle) -> None:
        from app.sessions import Session

        cap = self.session_options.max_sessions
        with self._lock:  # a place is reserved at once: tabs arriving together cannot pass the cap
            full = len(self._sessions) + self._pending >= cap or self._stop.is_set()
            if full:
                self.refused += 1
            else:
                self._pending += 1
        if full:
            client.gui.add_markdown(FULL_MESSAGE.format(n=cap))
            log.info("client %d refused: all %d sessions in use", client.client_id, cap)
            return
        try:
            client.camera.position, client.camera.look_at = self.camera
            session = Session(client, self.options, self._robot_for, label=f"#{client.client_id}")
            if self._started:
                session.start()
        finally:
            with self._lock:
                self._pending -= 1
        with self._lock:
            keep = not self._stop.is_set()
            if keep:
                self._sessions[client.client_id] = session
        if not keep:
            session.close(timeout=1.0)
            return
        if client.client_id not in self.server.get_clients():
            # The tab left while its session was being built: its disconnect may have found
            # nothing to free; whichever handler takes the session out closes it.
            with self._lock:
                mine = self._sessions.pop(client.client_id, None) is session
            if mine:
                session.close(timeout=1.0)
            return
        log.info("session %s opened", session.label)

    def _client_left(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self._sessions.pop(client.client_id, None)
        if session is not None:
            session.close(timeout=1.0)
            log.info("session %s closed", session.label)

    def _session_list(self, sessions: list[Session]) -> str:
        lines = [f"**sessions {len(sessions)} / {self.session_options.max_sessions}**"]
        lines += [s.status_line() for s in sessions]
        return "  \n".join(lines)

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        return self.server.get_port()

    def start(self) -> App:
        self._started = True
        for s in self.sessions():
            s.start()
        self._updater.start()
        return self

    def close(self, timeout: float = 1.0) -> bool:
        """Stop every session, the updater and the server; True if all ended in time."""
        t_end = time.perf_counter() + timeout
        self._stop.set()
        ok = True
        for s in self.sessions():
            ok = s.close(timeout=max(t_end - time.perf_counter(), 0.05)) and ok
        if self._updater.is_alive():
            self._updater.join(max(t_end - time.perf_counter(), 0.05))
            ok = ok and not self._updater.is_alive()
        stopper = threading.Thread(target=self.server.stop, daemon=True)
        stopper.start()
        stopper.join(max(t_end - time.perf_counter(), 0.05))
        return ok

    # ------------------------------------------------------------------ scene updater thread
    def _scene_loop(self) -> None:
        from app.sessions import FRAME_HZ

        period = 1.0 / FRAME_HZ
        t_next = time.perf_counter()
        # Ticks on a fixed schedule: a late wake-up (a loaded machine) is made up by the next
        # wait, not added to every later tick; more than a tick behind, the schedule restarts.
        while not self._stop.wait(max(t_next - time.perf_counter(), 0.0)):
            now = time.perf_counter()
            t_next = t_next + period if now - t_next < period else now + period
            sessions = self.sessions()
            listing = self._session_list(sessions) if self.per_client else None
            for s in sessions:
                if s.closed:
                    continue
                try:
                    s.tick(listing)
                except Exception:  # keep drawing; the failure is logged
                    if not s.closed:  # a tab that just closed may fail its last frame
                        log.exception("scene update of session %s failed", s.label)


# ---------------------------------------------------------------------------- CLI
# The flags are defined in app.core.serve_args (light to import, for --help).
def options_from_args(args: argparse.Namespace) -> ServeOptions:
    """Validated options (raises :class:`InvalidParameter` naming the bad parameter)."""
    scene = SCENES.get(args.scene)
    if scene is None:
        raise InvalidParameter(f"scene must be one of {sorted(SCENES)}, got {args.scene!r}")
    values = {f.name: getattr(args, f.name) for f in fields(Settings) if hasattr(args, f.name)}
    values["task"] = args.task or scene.task
    for name, value in scene.setup.settings:  # the scene's values unless a flag sets another
        if values.get(name) == RANGES[name].default:
            values[name] = value
    settings = Settings(**values)
    return ServeOptions(
        host=args.host,
        port=args.port,
        scene=args.scene,
        export_dir=args.export_dir,
        geometry=getattr(args, "geometry", "fitted"),
        settings=settings,
    )


def session_options_from_args(args: argparse.Namespace) -> SessionOptions:
    """``--sessions`` and ``--max-sessions`` (validated)."""
    from app.sessions import SessionOptions

    return SessionOptions(mode=args.sessions, max_sessions=args.max_sessions)


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=getattr(logging, args.log_level), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    options = options_from_args(args)
    criteria = parse_fail_on(args.fail_on)
    if criteria and args.headless_steps is None:
        raise InvalidParameter("--fail-on needs --headless-steps N (it judges a headless run)")
    from app.core import robot_arg

    robot = None if robot_arg.is_lwa4(args) else robot_arg.load(args.robot, options.geometry)
    if args.headless_steps is not None:
        summary = run_headless(options, args.headless_steps, robot)
        broken = verdict(summary, criteria)
        summary["failed"] = broken
        print(json.dumps(summary), flush=True)
        if broken:
            print(f"lwa4-avoid serve: failed: {'; '.join(broken)}", file=sys.stderr, flush=True)
            return 1
        return 0
    app = App(options, robot=robot, sessions=session_options_from_args(args)).start()
    stop = threading.Event()

    def _on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    if options.port not in (0, app.port):
        print(f"lwa4-avoid: port {options.port} is busy, using {app.port}", flush=True)
    print(f"lwa4-avoid: serving http://{options.host}:{app.port} (Ctrl+C to stop)", flush=True)
    try:
        while not stop.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    t0 = time.perf_counter()
    ok = app.close(timeout=1.0)
    print(f"lwa4-avoid: stopped in {time.perf_counter() - t0:.2f} s", flush=True)
    return 0 if ok else 1
