"""The static gallery: recordings that decode, numbers that are the runs', pages that play.

A short gallery (two scenes, one method, 0.6 s each) is built into a temporary folder. Each
``.viser`` file is decoded as viser's playback client reads it; the key numbers on the index
page and in gallery.json are compared with an independent headless run of the same settings;
and in headless Chromium, from a plain static file server, each recording's link loads the
arm and animates it.
"""

from __future__ import annotations

import functools
import http.server
import json
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import zstandard
from test_browser import ARGS, ARM_NODE, CHROMIUM, IN_CI, VIEWPORT

from app.gallery import FPS, GHOST, build, scene_of

SECONDS = 0.6
METHOD = "reciprocal"
SCENES = ("paper-6.2", "moving-obstacle")


def decode_viser(data: bytes) -> dict[str, Any]:
    """A ``.viser`` file: uint64 size, then zstd of (uint64 msgpack length, msgpack, buffers)."""
    size = int.from_bytes(data[:8], "little")
    inner = zstandard.ZstdDecompressor().decompress(data[8:], max_output_size=size)
    n = int.from_bytes(inner[:8], "little")
    return msgspec.msgpack.decode(inner[8 : 8 + n])


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]]]:
    out = tmp_path_factory.mktemp("gallery")
    rows = build(out, scenes=SCENES, methods=(METHOD,), seconds=SECONDS)
    return out, rows


def test_recordings_decode_with_both_arms_animated(site: tuple[Path, list[dict[str, Any]]]) -> None:
    out, rows = site
    assert [(r["scene"], r["method"]) for r in rows] == [(s, METHOD) for s in SCENES]
    for r in rows:
        path = out / "viewer" / "recordings" / r["file"]
        assert path.stat().st_size == r["bytes"]
        rec = decode_viser(path.read_bytes())
        n_frames = int(np.ceil(SECONDS * FPS))
        assert rec["durationSeconds"] == pytest.approx(n_frames / FPS, abs=1e-9)
        names = {m[1].get("name") for m in rec["messages"]}
        assert ARM_NODE in names and ARM_NODE.replace("/arm/", "/ghost/") in names
        # Every frame turns the main arm's second link; times ascend, one frame apart.
        # (the scene's initial state may hold one at t = 0 too).
        times = [t for t, m in rec["messages"] if m["type"] == "SetOrientationMessage" and m["name"] == ARM_NODE]
        frames = sorted(set(times))
        assert len(frames) == n_frames and len(times) <= n_frames + 1
        assert np.allclose(np.diff(frames), 1.0 / FPS, atol=1e-9)
    assert (out / "viewer" / "index.html").read_bytes()[:15] == b"<!doctype html>"


def test_key_numbers_are_the_runs(site: tuple[Path, list[dict[str, Any]]]) -> None:
    from app.core.settings import Settings
    from app.core.simcore import SimCore
    from app.sessions import scene_settings
    from robot import model as robot_model

    robot = robot_model.load(geometry="fitted")  # the gallery's (and the page's) geometry

    out, rows = site
    listed = json.loads((out / "gallery.json").read_text())["recordings"]
    assert listed == rows
    page = (out / "index.html").read_text()
    for r in rows:
        sc = scene_of(r["scene"])
        settings = replace(scene_settings(Settings(), sc), method=METHOD, compare=GHOST)
        core = SimCore(robot, settings, sc.obstacles, setup=sc.setup)
        core.run_steps(round(SECONDS / core.main.params.dt))
        s = core.summary(0.0)
        for key in ("min_clearance_mm", "ghost_min_clearance_mm", "max_tracking_error_mm", "collisions"):
            assert r[key] == s[key], key
        assert r["sim_time_s"] == pytest.approx(SECONDS)
        assert f"viewer/?playbackPath=recordings/{r['file']}&amp;initialCameraPosition=" in page
        assert f"{s['min_clearance_mm']:.1f} ({s['ghost_min_clearance_mm']:.1f})" in page


@pytest.fixture(scope="module")
def chromium() -> Iterator[Any]:
    if not CHROMIUM.exists():
        if IN_CI:
            pytest.fail(f"CI is set but Chromium is not installed at {CHROMIUM}")
        pytest.skip(f"Chromium is not installed at {CHROMIUM}")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


@pytest.mark.browser
def test_each_recording_plays_from_a_static_file_server(site: tuple[Path, list[dict[str, Any]]], chromium: Any) -> None:
    out, rows = site
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(out))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    page = chromium.new_page(viewport=VIEWPORT)
    try:
        page.goto(f"http://127.0.0.1:{httpd.server_address[1]}/index.html")
        links = page.locator("a", has_text="play")
        assert links.count() == len(rows)
        hrefs = [links.nth(k).get_attribute("href") for k in range(links.count())]
        for href in hrefs:
            page.goto(f"http://127.0.0.1:{httpd.server_address[1]}/{href}")
            page.wait_for_function(f"!!window.__viserMutable?.nodeRefFromName[{ARM_NODE!r}]", timeout=30000)
            js = f"window.__viserMutable.nodeRefFromName[{ARM_NODE!r}].quaternion.toArray()"
            seen = [np.array(page.evaluate(js))]
            for _ in range(10):  # the 0.6 s recording loops: some two looks 0.1 s apart differ
                time.sleep(0.1)
                seen.append(np.array(page.evaluate(js)))
            assert max(np.abs(q - seen[0]).max() for q in seen) > 1e-5, f"{href} does not animate the arm"
    finally:
        page.close()
        httpd.shutdown()
