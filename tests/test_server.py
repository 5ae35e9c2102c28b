"""The server without a browser: CLI, headless mode, bind address, shutdown, exports, clients."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import viser
from websockets.sync.client import connect

from app.cli import build_parser
from app.core.scenes import SCENES
from app.core.settings import ServeOptions, Settings
from app.gui import clamp_value
from app.headless import run_headless
from app.server import App, options_from_args
from robot.errors import InvalidParameter

LWA4 = [sys.executable, "-m", "app.cli"]
ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*LWA4, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.fixture
def app(robot: Any, tmp_path: Path) -> Any:
    a = App(ServeOptions(port=0, export_dir=str(tmp_path / "exports"), settings=Settings(task="loop")), robot)
    a.start()
    yield a
    a.close()


# ---------------------------------------------------------------------------- CLI
def test_defaults_bind_loopback_port_8080() -> None:
    args = build_parser(["serve"]).parse_args(["serve"])
    assert (args.host, args.port) == ("127.0.0.1", 8080)
    opts = options_from_args(args)
    assert opts.settings == Settings(task=SCENES["paper-6.2"].task)
    assert opts.settings.v_m == 20.0 and opts.settings.kn == 170.0


def test_headless_5000_steps_prints_the_summary_last() -> None:
    out = run_cli("serve", "--headless-steps", "5000")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("steps", "sim_time_s", "wall_s", "min_clearance_mm", "collisions", "max_tracking_error_mm"):
        assert key in summary
    assert summary["steps"] == 5000
    assert summary["sim_time_s"] == pytest.approx(5.0)
    # Section 6.2 with the paper's gains: the arm stays clear and the tip tracks within mm.
    assert summary["collisions"] == 0
    assert 50.0 < summary["min_clearance_mm"] < 300.0
    assert summary["max_tracking_error_mm"] < 5.0


def test_headless_matches_a_direct_simulation(robot: Any) -> None:
    # The headless summary is the library's own numbers: rerun the same steps directly (the
    # page's default has the arm's limits on).
    from robot.controller import ControllerParams
    from robot.model import load
    from robot.sim import Obstacles, SimParams, Simulation
    from robot.trajectory import Line

    summary = run_headless(ServeOptions(settings=Settings(task="line")), 1500)
    assert summary["geometry"] == "fitted"  # the page's default: the arm as drawn
    fitted = load(geometry="fitted")
    sim = Simulation(fitted, SimParams(controller=ControllerParams(limits="on")), Obstacles.of([[0.0, -0.06, 0.6]]))
    sim.trajectory = Line(tuple(sim.trajectory.point))
    sim.run(1.5)
    assert summary["max_tracking_error_mm"] == pytest.approx(sim.recorder.view("error").max() * 1000, abs=1e-3)
    assert summary["min_clearance_mm"] == pytest.approx(sim.recorder.view("link_min").min() * 1000, abs=1e-3)
    for key, value in sim.limit_report().items():
        assert summary[key] == value, key


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [("--v-m", "nan", "v_m must be finite"), ("--kp", "-5", "kp must be in"), ("--lambda", "0", "length_scale")],
)
def test_bad_cli_values_exit_2_naming_the_parameter(flag: str, value: str, message: str) -> None:
    out = run_cli("serve", "--headless-steps", "10", flag, value, timeout=60)
    assert out.returncode == 2
    assert message in out.stderr
    assert "Traceback" not in out.stderr


# ---------------------------------------------------------------------------- GUI values
def test_gui_clamps_to_the_range_and_says_why() -> None:
    assert clamp_value("v_m", 5.0) == (5.0, None)
    v, why = clamp_value("kp", 1e9)
    assert v == 20000.0 and why is not None and "[1, 20000] 1/s^2" in why
    v, why = clamp_value("v_m", float("nan"))
    assert v == 0.0 and why is not None and "finite" in why
    v, why = clamp_value("length_scale", -3.0)
    assert v == 0.005 and why is not None and "lambda" in why


def test_refused_change_keeps_the_running_settings(app: App) -> None:
    before = app.session.settings
    err = app.session.change(task="spiral")
    assert err is not None and "task must be one of" in err
    assert app.session.settings is before
    assert app.session.change(kv=300.0) is None
    deadline = time.monotonic() + 5
    while app.session.sim.latest.settings.kv != 300.0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert app.session.sim.latest.settings.kv == 300.0


# ---------------------------------------------------------------------------- security
def _listening_addresses(port: int) -> set[str]:
    """Local addresses listening on ``port`` from /proc/net/tcp{,6} (state 0A = LISTEN)."""
    found = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:
                found.add(addr)
    return found


def test_default_bind_is_loopback_only(app: App) -> None:
    assert app.server.get_host() == "127.0.0.1"
    assert _listening_addresses(app.port) == {"0100007F"}  # 127.0.0.1, nothing on 0.0.0.0


def test_exports_go_only_to_the_configured_folder(app: App, tmp_path: Path) -> None:
    deadline = time.monotonic() + 10
    while len(app.session.core.history) < 50 and time.monotonic() < deadline:
        time.sleep(0.05)
    path = app.session.export_csv()
    assert path.parent == (tmp_path / "exports").resolve()
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    assert header[:3] == ["t_s", "error_m", "e_N_rad_s"]
    assert len(lines) - 1 >= 50
    t = np.array([float(r.split(",")[0]) for r in lines[1:]])
    assert np.allclose(np.diff(t), 0.01, atol=1e-9)  # one row per 10 steps of 1 ms
    # No page action takes a path: the actions' signatures carry no file name.
    import inspect

    for name in ("download_csv", "record", "export_csv"):
        params = set(inspect.signature(getattr(app.session, name)).parameters)
        assert not params & {"path", "filename", "name", "folder", "directory"}


class _FakeClient:
    def __init__(self) -> None:
        self.files: list[tuple[str, bytes]] = []

    def send_file_download(self, filename: str, content: bytes, **_: Any) -> None:
        self.files.append((filename, content))


def test_recording_is_a_viser_file_with_a_player_beside_it(app: App, tmp_path: Path) -> None:
    client = _FakeClient()
    app.session.record(0.6, client)  # type: ignore[arg-type]
    deadline = time.monotonic() + 10
    while not client.files and time.monotonic() < deadline:
        time.sleep(0.05)
    assert client.files, "the recording never finished"
    name, content = client.files[0]
    assert name.endswith(".viser") and len(content) > 10_000
    folder = (tmp_path / "exports").resolve()
    assert (folder / name).read_bytes() == content
    assert (folder / "index.html").read_bytes()[:15] == b"<!doctype html>"


# ---------------------------------------------------------------------------- clients and shutdown
def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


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


def _drain(ws: Any) -> None:
    """Read like a browser does, so that the server's sends never back up."""
    try:
        while True:
            ws.recv()
    except Exception:
        return


def test_twenty_clients_connect_and_leave_repeatedly(app: App) -> None:
    url = f"ws://127.0.0.1:{app.port}"
    proto = [f"viser-v{viser.__version__}"]
    stop = threading.Event()

    def drag() -> None:  # one "client" keeps dragging the obstacle meanwhile
        k = 0
        while not stop.is_set():
            app.session._obstacle_dragged(1, (0.1 * np.sin(k / 10), -0.06, 0.6))
            k += 1
            time.sleep(0.02)

    dragger = threading.Thread(target=drag, daemon=True)
    dragger.start()
    rss0 = _rss_mb()
    t0 = app.session.sim.latest.main.t
    wall0 = time.perf_counter()
    try:
        for _ in range(3):
            sockets = [connect(url, subprotocols=proto, open_timeout=10) for _ in range(20)]  # type: ignore[arg-type]
            readers = []
            for ws in sockets:
                ws.recv(timeout=10)  # the scene replay starts
                ws.send(CAMERA)  # viser counts a client once it reports its camera
                readers.append(threading.Thread(target=_drain, args=(ws,), daemon=True))
                readers[-1].start()
            deadline = time.monotonic() + 10
            while len(app.server.get_clients()) < 20 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert len(app.server.get_clients()) >= 20
            for ws in sockets:
                ws.close()
            for r in readers:
                r.join(timeout=10)
            deadline = time.monotonic() + 10
            while app.server.get_clients() and time.monotonic() < deadline:
                time.sleep(0.05)
            assert not app.server.get_clients()
    finally:
        stop.set()
        dragger.join()
    sim_s, wall_s = app.session.sim.latest.main.t - t0, time.perf_counter() - wall0
    assert app.session.sim.alive and app.session.sim.status.failure is None
    assert sim_s > 0.3 * wall_s, f"the loop starved: {sim_s:.2f} s simulated in {wall_s:.2f} s"
    assert _rss_mb() - rss0 < 150.0


def test_close_stops_everything_within_1s(robot: Any, tmp_path: Path) -> None:
    a = App(ServeOptions(port=0, export_dir=str(tmp_path)), robot).start()
    time.sleep(0.5)
    t0 = time.perf_counter()
    assert a.close(timeout=1.0)
    assert time.perf_counter() - t0 < 1.2
    assert not a.session.sim.alive


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_the_server_within_1s(tmp_path: Path, signum: int) -> None:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [*LWA4, "serve", "--port", "0", "--export-dir", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=ROOT,
        env=env,
    )
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        line = ""
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if "serving http://127.0.0.1:" in line or not line:
                break
        assert "serving http://127.0.0.1:" in line, line
        time.sleep(0.5)
        t0 = time.monotonic()
        proc.send_signal(signum)
        rest, _ = proc.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, rest
    stopped = [ln for ln in rest.splitlines() if ln.startswith("lwa4-avoid: stopped in")]
    assert stopped, rest
    assert float(stopped[0].split()[-2]) <= 1.0
    assert elapsed < 5.0  # including the interpreter's own exit


def test_invalid_scene_is_refused() -> None:
    with pytest.raises(InvalidParameter, match="scene must be one of"):
        ServeOptions(scene="moon")


# ---------------------------------------------------------------------------- page actions
def _wait(pred: Any, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.02)


def test_add_resize_remove_up_to_24_obstacles(app: App) -> None:
    app.session.load_scene("empty")
    _wait(lambda: len(app.session.sim.latest.obstacles) == 0)
    uids = [app.session.add_obstacle() for _ in range(24)]
    assert None not in uids and len(set(uids)) == 24
    assert app.session.add_obstacle() is None  # the 25th is refused
    _wait(lambda: len(app.session.sim.latest.obstacles) == 24 and app.session.sim.latest.main.d.shape == (4, 24))
    assert app.session.edit_obstacle(uids[0], (0.3, 0.0, 0.5), 0.12) is None
    assert "obstacle radius" in (app.session.edit_obstacle(uids[0], (0.3, 0.0, 0.5), -1.0) or "")
    assert "finite" in (app.session.edit_obstacle(uids[0], (float("nan"), 0.0, 0.5), 0.1) or "")
    _wait(lambda: app.session.sim.latest.obstacles[0].radius == 0.12)
    for uid in uids[:20]:
        app.session.remove_obstacle(uid)  # type: ignore[arg-type]
    _wait(lambda: len(app.session.sim.latest.obstacles) == 4 and app.session.sim.latest.main.d.shape == (4, 4))
    assert app.session.sim.alive and app.session.sim.status.failure is None


def test_preset_scene_and_restore_defaults(app: App) -> None:
    app.session.change(v_m=3.0, kn=50.0)
    app.session.load_scene("patient")
    _wait(lambda: len(app.session.sim.latest.obstacles) == 8 and app.session.sim.latest.settings.task == "loop")
    assert app.session.sim.latest.obstacles == SCENES["patient"].obstacles
    assert app.session.settings.v_m == 3.0  # a preset changes obstacles and task, not the gains
    app.session.restore_defaults()
    _wait(lambda: app.session.sim.latest.settings == Settings(task=SCENES["paper-6.2"].task))


def test_dragged_target_is_followed(app: App) -> None:
    app.session.change(task="target")
    _wait(lambda: app.session.sim.latest.settings.task == "target")
    goal = (0.40, 0.10, 0.70)
    app.session._target_dragged(goal)  # what the target's transform control calls
    _wait(lambda: app.session.sim.latest.goal == goal)
    t0 = app.session.sim.latest.main.t
    _wait(lambda: app.session.sim.latest.main.t > t0 + 3.0, timeout=30)
    # The desired point follows the goal through a 4 rad/s critically damped filter (~3 s to
    # settle within a millimetre) and the tip tracks the desired point.
    assert np.linalg.norm(app.session.sim.latest.main.x_d - np.array(goal)) < 0.005
    assert np.linalg.norm(app.session.sim.latest.main.x - np.array(goal)) < 0.01
    _wait(lambda: app.session.view.target.visible)  # the draggable gizmo is shown for this task


def test_out_of_reach_target_is_damped_and_flagged(app: App) -> None:
    # 0.85 m from the shoulder, beyond the 0.727 m reach: the arm stretches out, J loses
    # rank, the damped pseudo-inverse keeps everything finite and the page says so.
    app.session.load_scene("empty")
    app.session.change(task="target")
    _wait(lambda: app.session.sim.latest.settings.task == "target" and not app.session.sim.latest.obstacles)
    app.session._target_dragged((0.85, 0.0, 0.3))
    _wait(lambda: app.session.sim.latest.main.damping2 > 0.0, timeout=30)
    m = app.session.sim.latest.main
    assert m.sigma_min < app.session.settings.controller().sigma_threshold
    assert np.isfinite(m.tau).all() and np.isfinite(m.q).all()
    _wait(lambda: "near a singularity: pseudo-inverse damped" in app.session.panel.status.content)
    assert app.session.sim.status.failure is None


def test_scene_updater_sends_30_frames_per_second(app: App) -> None:
    f0, t0 = app.session.frames_sent, time.perf_counter()
    time.sleep(2.0)
    rate = (app.session.frames_sent - f0) / (time.perf_counter() - t0)
    assert 15.0 < rate <= 31.0  # 30 Hz target (lower only when the machine is loaded); never more
