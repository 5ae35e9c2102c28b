"""The server on the wire: bytes and frames per client in real browsers, and session capacity.

``python -m app.server_bench --clients 1 10`` serves the page in this process and opens it in
headless Chromium (Debian's ``/usr/bin/chromium`` driven by playwright; software WebGL), 1 then
10 tabs at once, the plots folder open as the page starts. After a warm-up it counts, per tab,
the websocket bytes and frames the page receives, the arm's pose updates among them (decoded
from the page's own frames: :func:`pose_messages`), how often the arm's pose changes in the
page's three.js scene and how many frames the page draws (both bound by software WebGL here),
and meanwhile the server's real-time factor (simulated seconds per wall second).

``python -m app.server_bench --light --clients 1 10`` measures the same traffic with light
websocket clients (what the server sends when the tabs are on other machines).

``python -m app.server_bench --capacity`` measures how many per-client sessions run at real
time together: a server in ``--sessions per-client`` mode, light websocket clients (they
read every message like a browser but render nothing) added one at a time; each added
session must keep every session's real-time factor at :data:`REALTIME` or more and its pose
frames at :data:`MIN_POSE_FPS` or more over a window
(looked at twice when the first falls short: other processes share the machine). The largest
count reached with every smaller count at real time too is the capacity (the default of
``--max-sessions`` comes from it). Each row also gives the process's CPU use [cores] and the
machine's load average.

Both print a JSON report (``--json PATH`` also writes it); docs/PERFORMANCE.md quotes them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import threading
import time
from pathlib import Path
from typing import Any

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
ARM_NODE = "/arm/visual/link_1/link_2/link_3"
"""A link whose pose changes with the first joints: its changes are the pose updates seen."""
POSE_NODE = "/arm/visual/link_1/link_2"
"""The frame of the arm's second link (turned by joint 1): its orientation updates are counted."""
REALTIME = 0.97
"""Real-time factor a session must keep to count as running at real time."""
MIN_POSE_FPS = 27.0
"""Pose frames per second the server must keep sending each session's tab."""
POSE_PROBE_JS = """([name]) => {
  window.__poseChanges = 0;
  let last = null;
  const probe = () => {
    const m = window.__viserMutable, r = m && m.nodeRefFromName[name];
    const o = r && (r.current || r);
    if (o && o.matrixWorld) {
      o.updateWorldMatrix(true, false);
      const key = o.matrixWorld.elements.join(",");
      if (last !== null && key !== last) window.__poseChanges += 1;
      last = key;
    }
  };
  window.__poseProbe = setInterval(probe, 4);
}"""
"""Counts, every 4 ms, whether the link's world pose changed since the last look."""
RENDER_FRAME_JS = "window.__viserTestpoints.rendererInfo.render.frame"
"""Frames the page's renderer has drawn so far."""


def pose_messages(frame: bytes, node: str) -> int:
    """Orientation updates of ``node`` in one websocket frame of viser's wire format.

    A frame is two little-endian uint64 sizes (the msgpack payload, then its zstd-compressed
    form), the compressed payload, then raw binary buffers; the payload's ``messages`` are
    viser's messages as dicts with a ``type``.
    """
    import msgspec
    import zstandard

    size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    inner = msgspec.msgpack.decode(
        zstandard.ZstdDecompressor().decompress(frame[16 : 16 + packed], max_output_size=size)
    )
    return sum(1 for m in inner["messages"] if m.get("type") == "SetOrientationMessage" and m.get("name") == node)


def machine() -> dict[str, Any]:
    """The machine the figures were measured on."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
        "system": platform.system(),
    }


def browsers(
    n_clients: int,
    seconds: float,
    warmup: float = 6.0,
    scene: str = "paper-6.2",
    viewport: tuple[int, int] = (1400, 900),
    nice: int = 0,
) -> dict[str, Any]:
    """Open the page in ``n_clients`` headless Chromium tabs; per-tab traffic and the server's RTF.

    The server runs in its own process (``lwa4-avoid serve``), so that this process's work
    (playwright's copy of every websocket frame, decoding them) does not share its GIL; its
    real-time factor is read from the status panel's updates (the simulated time ``t``, fitted
    against the wall clock) by one more, light websocket client that reads them as they come
    (a tab that renders slowly also reads its messages late).

    Args:
        n_clients: Tabs open at once.
        seconds: Measured window [s] (after ``warmup`` [s] for the scene and the first plots).
        scene: Preset scene served (on its loop task, so that the arm keeps moving).
        viewport: Each tab's size [px] (software WebGL's cost grows with it).
        nice: Scheduling niceness of the browser (0: as the server; 19: the server first, as if
            the tabs rendered on other machines: software WebGL takes every core it can).
    """
    import re
    import subprocess
    import sys
    import tempfile

    import numpy as np
    from playwright.sync_api import sync_playwright

    cmd = [sys.executable, "-m", "app.cli", "serve", "--port", "0", "--scene", scene, "--task", "loop"]
    server = subprocess.Popen([*cmd, "--log-level", "WARNING"], stdout=subprocess.PIPE, text=True)
    assert server.stdout is not None
    url = ""
    for line in server.stdout:
        m = re.search(r"serving (http://\S+) ", line)
        if m:
            url = m.group(1) + "/"
            break
    if not url:
        raise RuntimeError(f"the server did not start: {' '.join(cmd)}")
    counts = [{"bytes": 0, "frames": 0, "poses": 0} for _ in range(n_clients)]
    counting = threading.Event()

    def counter(k: int) -> Any:
        def on_frame(payload: str | bytes) -> None:
            if counting.is_set():
                counts[k]["bytes"] += len(payload)
                counts[k]["frames"] += 1
                if isinstance(payload, bytes):
                    counts[k]["poses"] += pose_messages(payload, POSE_NODE)

        return lambda ws: ws.on("framereceived", on_frame)

    sim_t: list[tuple[float, float]] = []
    try:
        with sync_playwright() as p:
            exe = str(CHROMIUM)
            if nice:
                wrapper = Path(tempfile.mkdtemp(prefix="lwa4-bench-")) / "chromium"
                wrapper.write_text(f'#!/bin/sh\nexec nice -n {int(nice)} {CHROMIUM} "$@"\n')
                wrapper.chmod(0o755)
                exe = str(wrapper)
            browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
            pages = []
            for k in range(n_clients):
                page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
                page.on("websocket", counter(k))
                page.goto(url)
                pages.append(page)
            for page in pages:
                page.wait_for_function(f"!!window.__viserMutable?.nodeRefFromName[{ARM_NODE!r}]", timeout=120000)
                page.evaluate(POSE_PROBE_JS, [ARM_NODE])
            pages[0].wait_for_timeout(warmup * 1000)  # playwright delivers events while it waits
            probes0 = [_probe(page) for page in pages]
            stop = threading.Event()
            status: list[tuple[float, float]] = []
            reader = _light_client(url.replace("http://", "ws://").rstrip("/"), stop, sim_t=status)
            pages[0].wait_for_timeout(1000)
            counting.set()
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                pages[0].wait_for_timeout(100)
            counting.clear()
            wall = time.perf_counter() - t0
            stop.set()
            reader.join(2)
            sim_t = [(w, t) for w, t in status if t0 <= w <= t0 + wall]
            probes = [_probe(page) for page in pages]
            spans = [b[0] - a[0] for a, b in zip(probes0, probes, strict=True)]
            poses = [(b[1] - a[1]) / w for a, b, w in zip(probes0, probes, spans, strict=True)]
            renders = [(b[2] - a[2]) / w for a, b, w in zip(probes0, probes, spans, strict=True)]
            browser.close()
    finally:
        server.terminate()
        server.wait(10)
    w, t = np.array(sim_t).T if len(sim_t) > 2 else (np.zeros(0), np.zeros(0))
    rtf = float(np.polyfit(w, t, 1)[0]) if len(w) > 2 else float("nan")
    return {
        "clients": n_clients,
        "viewport": f"{viewport[0]}x{viewport[1]}",
        "browser_nice": nice,
        "seconds": round(wall, 2),
        "bytes_per_s": _spread([c["bytes"] / wall for c in counts], 0),
        "frames_per_s": _spread([c["frames"] / wall for c in counts], 1),
        "pose_updates_received_per_s": _spread([c["poses"] / wall for c in counts], 1),
        "pose_changes_drawn_per_s": _spread(poses, 1),
        "rendered_frames_per_s": _spread(renders, 1),
        "server_rtf": round(rtf, 3),
    }


def _probe(page: Any) -> tuple[float, int, int]:
    """(wall time, pose changes drawn, frames rendered) of one page, read at once."""
    changes, frames = page.evaluate(f"[window.__poseChanges, {RENDER_FRAME_JS}]")
    return time.perf_counter(), int(changes), int(frames)


def _spread(values: list[float], digits: int) -> dict[str, float]:
    return {
        "mean": round(statistics.fmean(values), digits),
        "min": round(min(values), digits),
        "max": round(max(values), digits),
    }


def status_times(frame: bytes) -> list[float]:
    """Simulated times ``t`` [s] of the status panel updates in one websocket frame."""
    import re

    import msgspec
    import zstandard

    size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    inner = msgspec.msgpack.decode(
        zstandard.ZstdDecompressor().decompress(frame[16 : 16 + packed], max_output_size=size)
    )
    out = []
    for m in inner["messages"]:
        text = m.get("updates", {}).get("_markdown") if m.get("type") == "GuiUpdateMessage" else None
        hit = re.match(r"\*\*t = ([0-9.]+) s\*\*", text) if isinstance(text, str) else None
        if hit:
            out.append(float(hit.group(1)))
    return out


def _light_client(
    url: str,
    stop: threading.Event,
    counts: dict[str, int] | None = None,
    sim_t: list[tuple[float, float]] | None = None,
) -> threading.Thread:
    """A websocket client that reports a camera (viser then counts it) and reads everything.

    With ``counts``, each frame read while ``counts["on"]`` is set adds to its ``bytes``,
    ``frames`` and ``poses`` (the arm's pose updates in it, :func:`pose_messages`). With
    ``sim_t``, each status update appends (wall time, simulated time ``t``).
    """
    import msgspec
    import viser
    from websockets.sync.client import connect

    ws = connect(url, subprotocols=[f"viser-v{viser.__version__}"], open_timeout=20)  # type: ignore[list-item]
    ws.recv(timeout=20)
    camera = {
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
    ws.send(msgspec.msgpack.encode(camera))

    def read() -> None:
        try:
            while not stop.is_set():
                try:
                    frame = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                if counts is not None and counts["on"] and isinstance(frame, bytes):
                    counts["bytes"] += len(frame)
                    counts["frames"] += 1
                    counts["poses"] += pose_messages(frame, POSE_NODE)
                if sim_t is not None and isinstance(frame, bytes):
                    sim_t.extend((time.perf_counter(), t) for t in status_times(frame))
        except Exception:
            return
        finally:
            ws.close()

    t = threading.Thread(target=read, daemon=True)
    t.start()
    return t


def light_clients(n_clients: int, seconds: float, warmup: float = 4.0) -> dict[str, Any]:
    """The shared page's traffic to ``n_clients`` light websocket clients (no browser's CPU).

    The same measures as :func:`browsers` for what the server sends, without the rendering
    tabs competing for the machine's cores.
    """
    from app.core.settings import ServeOptions, Settings
    from app.server import App

    app = App(ServeOptions(port=0, export_dir="out/exports", settings=Settings(task="loop"))).start()
    stop = threading.Event()
    counts = [{"on": 0, "bytes": 0, "frames": 0, "poses": 0} for _ in range(n_clients)]
    try:
        readers = [_light_client(f"ws://127.0.0.1:{app.port}", stop, c) for c in counts]
        time.sleep(warmup)
        t0, f0, sim0 = time.perf_counter(), app.session.frames_sent, app.session.sim.latest.main.t
        for c in counts:
            c["on"] = 1
        time.sleep(seconds)
        for c in counts:
            c["on"] = 0
        wall = time.perf_counter() - t0
        frames_sent, rtf = (app.session.frames_sent - f0) / wall, (app.session.sim.latest.main.t - sim0) / wall
    finally:
        stop.set()
        for r in readers:
            r.join(2)
        app.close(timeout=3.0)
    return {
        "light_clients": n_clients,
        "seconds": round(wall, 2),
        "bytes_per_s": _spread([c["bytes"] / wall for c in counts], 0),
        "frames_per_s": _spread([c["frames"] / wall for c in counts], 1),
        "pose_updates_received_per_s": _spread([c["poses"] / wall for c in counts], 1),
        "server_pose_frames_per_s": round(frames_sent, 1),
        "server_rtf": round(rtf, 3),
    }


def _keeps_up(row: dict[str, Any]) -> bool:
    return bool(row["min_rtf"] >= REALTIME and row["min_pose_frames_per_s"] >= MIN_POSE_FPS)


def _window(sessions: list[Any], seconds: float) -> dict[str, Any]:
    """Every session's real-time factor over one window, and the process's CPU use meanwhile."""
    t0 = [(s, s.sim.latest.main.t, s.frames_sent) for s in sessions]
    w0, c0 = time.perf_counter(), time.process_time()
    time.sleep(seconds)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    rtfs = [(s.sim.latest.main.t - t) / wall for s, t, _ in t0]
    frames = [(s.frames_sent - f) / wall for s, _, f in t0]
    return {
        "sessions": len(sessions),
        "min_rtf": round(min(rtfs), 3),
        "mean_rtf": round(statistics.fmean(rtfs), 3),
        "min_pose_frames_per_s": round(min(frames), 1),
        "process_cores": round(cpu / wall, 2),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def capacity(max_sessions: int = 12, seconds: float = 4.0, warmup: float = 2.0) -> dict[str, Any]:
    """Per-client sessions at real time together, added one light client at a time.

    Args:
        max_sessions: Most sessions tried.
        seconds: Window each count is measured over [s] (after ``warmup`` [s]).
    """
    from app.core.settings import ServeOptions, Settings
    from app.server import App
    from app.sessions import SessionOptions

    app = App(
        ServeOptions(port=0, export_dir="out/exports", settings=Settings(task="loop")),
        sessions=SessionOptions("per-client", max_sessions),
    ).start()
    url = f"ws://127.0.0.1:{app.port}"
    stop = threading.Event()
    readers: list[threading.Thread] = []
    rows: list[dict[str, Any]] = []
    best = 0
    try:
        for k in range(1, max_sessions + 1):
            readers.append(_light_client(url, stop))
            t_end = time.monotonic() + 30
            while len(app.sessions()) < k and time.monotonic() < t_end:
                time.sleep(0.05)
            time.sleep(warmup)
            sessions = app.sessions()
            row = _window(sessions, seconds)
            if not _keeps_up(row):  # other processes share the machine: a second look
                row = max(row, _window(sessions, seconds), key=lambda r: (_keeps_up(r), r["min_rtf"]))
            rows.append(row)
            print(json.dumps(row), flush=True)
            if _keeps_up(row) and best == len(sessions) - 1:
                best = len(sessions)
            if row["min_rtf"] < REALTIME - 0.1 or row["min_pose_frames_per_s"] < MIN_POSE_FPS - 5:
                break  # well below: more sessions only fall further
    finally:
        stop.set()
        for r in readers:
            r.join(2)
        app.close(timeout=3.0)
    return {"capacity": best, "realtime_threshold": REALTIME, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.server_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, nargs="*", default=[1, 10], help="tab counts to measure (default 1 10)")
    parser.add_argument("--seconds", type=float, default=10.0, help="measured window per count [s]")
    parser.add_argument("--capacity", action="store_true", help="measure per-client session capacity instead")
    parser.add_argument(
        "--light",
        action="store_true",
        help="light websocket clients instead of browsers (no rendering on this machine)",
    )
    parser.add_argument("--max-sessions", type=int, default=12, help="most sessions the capacity run tries")
    parser.add_argument("--nice", type=int, default=0, help="niceness of the browser processes (19: the server first)")
    parser.add_argument("--viewport", default="1400x900", help="browser tab size WxH [px] (default 1400x900)")
    parser.add_argument("--json", default=None, help="also write the report to this file")
    args = parser.parse_args(argv)
    report: dict[str, Any] = {"machine": machine()}
    if args.capacity:
        report["capacity"] = capacity(args.max_sessions)
    else:
        key = "light_clients" if args.light else "browsers"
        report[key] = []
        for n in args.clients:
            w, h = (int(v) for v in args.viewport.lower().split("x"))
            row = (
                light_clients(n, args.seconds)
                if args.light
                else browsers(n, args.seconds, viewport=(w, h), nice=args.nice)
            )
            print(json.dumps(row), flush=True)
            report[key].append(row)
    text = json.dumps(report, indent=1)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
