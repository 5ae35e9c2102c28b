"""Per-client sessions with light websocket clients: own simulation, cap, freed on leave."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import viser
import zstandard
from waiting import wait_until
from websockets.sync.client import connect

from app.core.settings import ServeOptions, Settings
from app.server import FULL_MESSAGE, App
from app.sessions import SessionOptions
from robot.errors import InvalidParameter

CAMERA = msgspec.msgpack.encode(
    {
        "type": "ViewerCameraMessage",
        "wxyz": (1.0, 0.0, 0.0, 0.0),
        "position": (1.0, -1.0, 1.0),
        "fov": 1.0,
        "near": 0.01,
        "far": 100.0,
        "image_height": 480,
        "image_width": 640,
        "look_at": (0.0, 0.0, 0.5),
        "up_direction": (0.0, 0.0, 1.0),
    }
)


class Client:
    """A light websocket client: reports a camera, reads and decodes every message."""

    def __init__(self, port: int) -> None:
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10)  # type: ignore[list-item]
        self.markdown: list[str] = []
        self._zstd = zstandard.ZstdDecompressor()
        self._keep(self.ws.recv(timeout=10))
        self.ws.send(CAMERA)
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _keep(self, raw: Any) -> None:
        size, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
        inner = msgspec.msgpack.decode(self._zstd.decompress(raw[16 : 16 + packed], max_output_size=size))
        for m in inner["messages"]:
            if m["type"] == "GuiMarkdownMessage":
                self.markdown.append(str(m["props"]["_markdown"]))

    def _read(self) -> None:
        try:
            while True:
                self._keep(self.ws.recv())
        except Exception:
            return

    def close(self) -> None:
        self.ws.close()
        self.thread.join(5)


@pytest.fixture
def per_client(robot: Any, tmp_path: Path) -> Any:
    app = App(
        ServeOptions(port=0, export_dir=str(tmp_path), settings=Settings(task="loop")),
        robot,
        SessionOptions("per-client", max_sessions=2),
    ).start()
    yield app
    assert app.close(timeout=2.0)


def test_session_options_are_validated() -> None:
    with pytest.raises(InvalidParameter, match="sessions must be one of"):
        SessionOptions("everyone")
    with pytest.raises(InvalidParameter, match="max-sessions must be >= 1"):
        SessionOptions("per-client", 0)


def test_each_client_gets_its_own_simulation_and_obstacles(per_client: App) -> None:
    a, b = Client(per_client.port), Client(per_client.port)
    try:
        wait_until(lambda: len(per_client.sessions()) == 2, 20, "two sessions")
        s1, s2 = per_client.sessions()
        assert s1.core is not s2.core and s1.sim is not s2.sim
        assert s1.sim.alive and s2.sim.alive
        wait_until(lambda: s1.sim.latest.main.t > 0.2 and s2.sim.latest.main.t > 0.2, 10, "both running")
        (uid, ob), centre2 = s1.obstacle_items()[0], s2.obstacle_items()[0][1].centre
        moved = (ob.centre[0] + 0.2, ob.centre[1], ob.centre[2])
        assert s1.edit_obstacle(uid, moved, ob.radius) is None
        wait_until(lambda: np.allclose(s1.sim.latest.main.obstacle_centres[0], moved, atol=1e-3), 10, "moved in #1")
        assert s2.obstacle_items()[0][1].centre == centre2
        assert np.allclose(s2.sim.latest.main.obstacle_centres[0], centre2, atol=1e-12)
        s1.change(v_m=5.0)
        wait_until(lambda: s1.sim.latest.settings.v_m == 5.0, 5, "v_m in #1")
        assert s2.sim.latest.settings.v_m == 20.0
        # Each status panel lists every session with its loop rate and real-time factor.
        wait_until(lambda: "sessions 2 / 2" in s1.panel.sessions.content, 5, "session list")
        listing = s2.panel.sessions.content
        assert f"{s1.label}: loop" in listing and f"{s2.label}: loop" in listing and "real time ×" in listing
    finally:
        a.close()
        b.close()


def test_a_tab_over_the_cap_is_told_and_a_closed_tab_frees_its_session(per_client: App) -> None:
    a, b = Client(per_client.port), Client(per_client.port)
    c: Client | None = None
    try:
        wait_until(lambda: len(per_client.sessions()) == 2, 20, "two sessions")
        c = Client(per_client.port)
        wait_until(lambda: per_client.refused == 1, 10, "the third tab refused")
        full = FULL_MESSAGE.format(n=2)
        wait_until(lambda: full in c.markdown, 10, "the message in the third tab")  # type: ignore[union-attr]
        assert len(per_client.sessions()) == 2
        before = per_client.sessions()
        a.close()
        wait_until(lambda: len(per_client.sessions()) == 1, 10, "the session of the closed tab dropped")
        (first,) = [s for s in before if s not in per_client.sessions()]
        sim = first.sim
        wait_until(lambda: not sim.alive, 5, "its simulation stopped")
        assert first.closed and first not in per_client.sessions()
        t = sim.latest.main.t
        time.sleep(0.3)
        assert sim.latest.main.t == t, "a freed session still steps"
        d = Client(per_client.port)  # the freed place is taken by the next tab
        try:
            wait_until(lambda: len(per_client.sessions()) == 2, 20, "a new session in the freed place")
        finally:
            d.close()
    finally:
        for x in (a, b, c):
            if x is not None:
                x.close()


def test_shared_mode_has_one_session_for_every_client(robot: Any, tmp_path: Path) -> None:
    app = App(ServeOptions(port=0, export_dir=str(tmp_path)), robot).start()
    try:
        a, b = Client(app.port), Client(app.port)
        wait_until(lambda: len(app.server.get_clients()) == 2, 10, "two clients")
        assert app.sessions() == [app.session]
        a.close()
        b.close()
        assert app.session.sim.alive  # the shared simulation outlives its watchers
    finally:
        assert app.close(timeout=2.0)
    other = App(ServeOptions(port=0, export_dir=str(tmp_path)), robot, SessionOptions("per-client"))
    try:
        with pytest.raises(InvalidParameter, match="per-client"):
            other.session  # noqa: B018
    finally:
        assert other.close(timeout=2.0)


def test_tabs_arriving_together_cannot_pass_the_cap(per_client: App) -> None:
    clients: list[Client] = []
    lock = threading.Lock()

    def join() -> None:
        c = Client(per_client.port)
        with lock:
            clients.append(c)

    threads = [threading.Thread(target=join) for _ in range(5)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    try:
        wait_until(lambda: per_client.refused == 3, 20, "three of five tabs refused")
        wait_until(lambda: len(per_client.sessions()) == 2, 20, "two sessions")
        time.sleep(0.5)
        assert len(per_client.sessions()) == 2 and per_client.refused == 3
    finally:
        for c in clients:
            c.close()
    wait_until(lambda: not per_client.sessions(), 10, "every session freed")
