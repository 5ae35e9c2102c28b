"""The page in headless Chromium: scene drawn, GUI edits reach the server, the arm avoids.

Needs Debian's Chromium at /usr/bin/chromium (`.ci/run` installs it). Skipped without it on
a developer's machine; when the environment variable ``CI`` is set, a missing Chromium fails
these tests instead (CI must run them).
Set ``LWA4_SCREENSHOT_DIR=docs/screenshots`` to refresh the README's screenshots.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from waiting import wait_until

CHROMIUM = Path("/usr/bin/chromium")
IN_CI = bool(os.environ.get("CI"))
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists() and not IN_CI, reason="Chromium is not installed at /usr/bin/chromium"),
]

ARGS = [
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
VIEWPORT = {"width": 1400, "height": 900}
ARM_NODE = "/arm/visual/link_1/link_2"
OBSTACLE_NODE = "/obstacles/1/sphere"


@pytest.fixture(scope="module")
def app(robot: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    from app.core.settings import ServeOptions, Settings
    from app.server import App

    exports = str(tmp_path_factory.mktemp("exports"))
    a = App(ServeOptions(port=0, scene="paper-6.2", export_dir=exports, settings=Settings(task="line")), robot).start()
    yield a
    assert a.close(timeout=1.0)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not CHROMIUM.exists():  # only reached with CI set: the skip is off there
        pytest.fail(f"CI is set but Chromium is not installed at {CHROMIUM}: the browser tests must run in CI")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = Path(os.environ.get("LWA4_SCREENSHOT_DIR") or tmp_path_factory.mktemp("screenshots"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def open_page(browser: Any, app: Any) -> Any:
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(f"http://127.0.0.1:{app.port}/")
    page.wait_for_function("window.__viserTestpoints && window.__viserTestpoints.rendererInfo", timeout=30000)
    for name in (ARM_NODE, OBSTACLE_NODE):
        page.wait_for_function(f"!!window.__viserMutable.nodeRefFromName[{name!r}]", timeout=30000)
    frame0 = page.evaluate("window.__viserTestpoints.rendererInfo.render.frame")
    page.wait_for_function(f"window.__viserTestpoints.rendererInfo.render.frame >= {frame0 + 2}", timeout=30000)
    return page


def dismiss_notifications(page: Any) -> None:
    for button in page.locator(".mantine-Notification-closeButton").all():
        try:
            button.click(timeout=2000)
        except Exception:
            pass


def set_number(page: Any, label: str, value: float, check: Callable[[], bool] | None = None) -> None:
    """Type into the number box beside a slider and press Enter; retry until ``check()``."""
    slider_id = page.locator("label", has_text=label).first.get_attribute("for")
    box = page.locator(f'[id="{slider_id}"]').locator("xpath=..").locator("input.mantine-NumberInput-input")
    for _ in range(3):
        box.fill(f"{value:g}")
        box.press("Enter")
        if check is None:
            return
        try:
            wait_until(check, 5, f"{label} = {value:g} on the server")
            return
        except AssertionError:
            continue
    raise AssertionError(f"{label} = {value:g} never reached the server")


def choose(page: Any, label: str, option: str) -> None:
    """Pick an option of a dropdown."""
    input_id = page.locator("label", has_text=label).first.get_attribute("for")
    page.locator(f'[id="{input_id}"]').click()
    page.get_by_role("option", name=option, exact=True).click()


def click_button(page: Any, text: str) -> None:
    page.get_by_role("button", name=text, exact=True).click()


def pixel_counts(png: Path) -> tuple[int, int]:
    """(dark arm-module pixels, obstacle-orange pixels) in the 3D view, left of the panel."""
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    view = img[:, : int(VIEWPORT["width"] * 0.68)]
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    dark = (r < 60) & (g < 60) & (b < 60)
    orange = (r > 120) & (r > g + 30) & (g > b + 20) & (r - b > 90)
    return int(dark.sum()), int(orange.sum())


def test_page_draws_arm_and_gui_drives_server(app: Any, browser: Any, shots: Path) -> None:
    page = open_page(browser, app)
    try:
        dismiss_notifications(page)
        # Make the obstacle easy to see for the pixel check: radius 0.05 m.
        set_number(page, "obstacle radius [m]", 0.05, lambda: app.session.sim.latest.obstacles[0].radius == 0.05)
        page.mouse.move(200, 200)
        time.sleep(1.0)
        png = shots / "page.png"
        page.screenshot(path=str(png))
        dark, orange = pixel_counts(png)
        assert dark > 2000, f"arm not drawn: {dark} dark pixels"
        assert orange > 200, f"obstacle not drawn: {orange} orange pixels"

        # v_m through the number box: the settings and the running simulation both change.
        set_number(page, "v_m [m/s]", 5)
        wait_until(lambda: app.session.sim.latest.settings.v_m == 5.0, 5, "v_m = 5 on the server")
        assert app.session.settings.v_m == 5.0
        assert app.session.core.main.params.objective.v_m == 5.0
        # Out of range: clamped to the range, and the page says why.
        set_number(page, "Kp [1/s²]", 90000)
        wait_until(lambda: app.session.sim.latest.settings.kp == 20000.0, 5, "Kp clamped to 20000")
        assert "must be in [1, 20000] 1/s^2: clamped to 20000" in app.session.panel.message.content
        page.get_by_text("clamped to 20000").first.wait_for(timeout=5000)  # and the page shows it
        set_number(page, "Kp [1/s²]", 200)
        wait_until(lambda: app.session.sim.latest.settings.kp == 200.0, 5, "Kp back to 200")

        # The method through the dropdown.
        choose(page, "method", "reciprocal")
        wait_until(lambda: app.session.sim.latest.settings.method == "reciprocal", 5, "method = reciprocal")
        assert type(app.session.core.main.params.objective).__name__ == "ReciprocalDistance"
        choose(page, "method", "escape-velocity")
        set_number(page, "v_m [m/s]", 20)
        wait_until(
            lambda: (
                app.session.sim.latest.settings.method == "escape-velocity"
                and app.session.sim.latest.settings.v_m == 20.0
            ),
            5,
            "escape velocity, v_m = 20",
        )

        # Hold the tip at q0, then move the obstacle into the forearm's way through the GUI.
        # lambda = 0.1 m: with the paper's literal 1 m, exp(-d) barely decays and the arm
        # would already move away from the obstacle while it is still far above.
        target = (0.276, 0.08, 0.676)  # 80 mm beside the forearm's middle: penetrating by 10 mm
        set_number(page, "lambda [m]", 0.1)
        choose(page, "task", "hold")
        set_number(page, "obstacle z [m]", 1.45)  # far above the arm
        wait_until(lambda: app.session.sim.latest.obstacles[0].centre[2] == 1.45, 5, "obstacle lifted")
        click_button(page, "Reset")
        wait_until(
            lambda: (
                app.session.sim.latest.settings.task == "hold"
                and app.session.sim.latest.settings.length_scale == 0.1
                and 0 < app.session.sim.latest.main.t < 1.0
            ),
            5,
            "reset",
        )
        # Place x and y up there, then drop it in with one z edit.
        set_number(page, "obstacle x [m]", target[0])
        set_number(page, "obstacle y [m]", target[1])
        wait_until(
            lambda: app.session.sim.latest.obstacles[0].centre[:2] == target[:2], 5, "obstacle above the forearm"
        )
        t_before = app.session.sim.latest.main.t
        set_number(page, "obstacle z [m]", target[2])
        wait_until(
            lambda: np.allclose(app.session.sim.latest.obstacles[0].centre, target, atol=1e-6), 5, "obstacle moved"
        )
        wait_until(lambda: app.session.sim.latest.main.t > t_before + 3.0, 30, "3 s of simulated time")
        # The server's own 100 Hz history: one obstacle, so a link's clearance is to it.
        h = app.session.core.history
        rows = h.rows()
        rows = rows[rows[:, h.index["t_s"]] > t_before]
        clearance = np.min([rows[:, h.index[f"clearance_{r}_m"]] for r in app.session.robot.segment_roles], axis=0)
        error = rows[:, h.index["error_m"]]
        assert clearance[0] > 0.5, "the obstacle was not far above the arm before the drop"
        assert clearance.min() < 0.0, f"the obstacle did not land in the arm: {clearance.min() * 1000:.1f} mm"
        assert clearance[-1] > 0.03, f"clearance did not recover: {clearance[-1] * 1000:.1f} mm"
        assert error.max() < 0.005, f"tip stopped tracking: {error.max() * 1000:.2f} mm"
        page.locator("label", has_text="show link capsules").first.click()
        page.mouse.move(200, 200)
        time.sleep(1.0)
        page.screenshot(path=str(shots / "avoiding.png"))

        # Compare mode: the ghost arm appears and feeds the plots. (Not the reciprocal method
        # here: from this penetrating start its 1/d^2 speed diverges, which the thread tests
        # cover.)
        choose(page, "compare with", "min-distance")
        wait_until(lambda: app.session.sim.latest.ghost is not None, 5, "ghost arm")
        page.wait_for_function("!!window.__viserMutable.nodeRefFromName['/ghost/visual/link_1/link_2']")
        click_button(page, "Reset")  # both arms start at q0 with the obstacle in the forearm
        wait_until(
            lambda: app.session.sim.latest.ghost is not None and app.session.sim.latest.main.t > 1.5,
            30,
            "1.5 s of both arms",
        )
        page.mouse.move(200, 200)
        time.sleep(0.5)
        page.screenshot(path=str(shots / "compare.png"))
        page.get_by_text("tracking error ||e|| [mm]").first.scroll_into_view_if_needed()
        time.sleep(1.0)  # plots refresh at 5 Hz
        page.screenshot(path=str(shots / "plots.png"))
        rows = app.session.core.history.rows(20)
        assert np.isfinite(rows[:, app.session.core.history.index["ghost_error_m"]]).all()
    finally:
        page.close()


def test_two_clients_one_leaves(app: Any, browser: Any) -> None:
    app.session.change(task="loop", compare="off")
    app.session.reset()
    wait_until(lambda: app.session.sim.status.failure is None and app.session.sim.latest.main.t > 0.2, 10, "running")
    first, second = open_page(browser, app), open_page(browser, app)
    try:
        wait_until(lambda: len(app.server.get_clients()) >= 2, 10, "two clients")
        time.sleep(0.5)
        first.close()
        wait_until(lambda: len(app.server.get_clients()) == 1, 10, "one client left")
        steps0 = app.session.sim.latest.main.steps
        js = f"window.__viserMutable.nodeRefFromName[{ARM_NODE!r}].quaternion.toArray()"
        n_nodes = "Object.keys(window.__viserMutable.nodeRefFromName).length"
        second.evaluate(f"window.__armRef = window.__viserMutable.nodeRefFromName[{ARM_NODE!r}]")
        q_a, count_a = np.array(second.evaluate(js)), second.evaluate(n_nodes)
        time.sleep(1.5)
        q_b, count_b = np.array(second.evaluate(js)), second.evaluate(n_nodes)
        # Poses change, nodes are not recreated.
        assert count_a == count_b
        assert second.evaluate(f"window.__viserMutable.nodeRefFromName[{ARM_NODE!r}] === window.__armRef")
        assert app.session.sim.latest.main.steps > steps0 + 300, "the simulation stopped"
        assert app.session.sim.alive
        assert np.abs(q_a - q_b).max() > 1e-4, "the remaining client stopped receiving poses"
    finally:
        for p in (first, second):
            if not p.is_closed():
                p.close()


class _Downloads:
    def __init__(self) -> None:
        self.names: list[str] = []

    def send_file_download(self, filename: str, content: bytes, **_: Any) -> None:
        self.names.append(filename)


def test_recording_plays_back_without_the_server(app: Any, browser: Any) -> None:
    import functools
    import http.server
    import threading

    app.session.change(task="loop", compare="off")
    client = _Downloads()
    app.session.record(2.0, client)
    wait_until(lambda: client.names, 20, "the recording to finish")
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(app.export_dir))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    page = browser.new_page(viewport=VIEWPORT)
    try:
        # A plain static file server: index.html (viser's client) plus the .viser file.
        page.goto(f"http://127.0.0.1:{httpd.server_address[1]}/?playbackPath={client.names[0]}")
        page.wait_for_function("window.__viserTestpoints && window.__viserTestpoints.rendererInfo", timeout=30000)
        page.wait_for_function(f"!!window.__viserMutable.nodeRefFromName[{ARM_NODE!r}]", timeout=30000)
        js = f"window.__viserMutable.nodeRefFromName[{ARM_NODE!r}].quaternion.toArray()"
        q_a = np.array(page.evaluate(js))
        time.sleep(0.8)
        q_b = np.array(page.evaluate(js))
        assert np.abs(q_a - q_b).max() > 1e-4, "the recording does not animate the arm"
    finally:
        page.close()
        httpd.shutdown()


# ---------------------------------------------------------------------------- the feeding scene
SPOON_NODE = "/arm/visual/link_1/link_2/link_3/link_4/link_5/link_6/link_7/spoon/spoon_handle_mesh"
"""The spoon's grip in the page's scene tree (the arm drawn from ``lwa4_spoon.urdf``)."""


@pytest.fixture(scope="module")
def feeding_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    from app import cli
    from app.server import App, options_from_args

    exports = str(tmp_path_factory.mktemp("feeding-exports"))
    args = cli.build_parser().parse_args(["serve", "--scene", "feeding", "--port", "0", "--export-dir", exports])
    a = App(options_from_args(args)).start()  # loads the arm with the spoon, as `serve --scene feeding`
    yield a
    assert a.close(timeout=1.0)


def node_names(page: Any) -> set[str]:
    return set(page.evaluate("Object.keys(window.__viserMutable.nodeRefFromName)"))


def test_feeding_page_draws_patient_spoon_and_switches_arms(feeding_app: Any, browser: Any, shots: Path) -> None:
    from robot import patient

    app = feeding_app
    assert app.session.robot.tool == "spoon" and app.session.core.setup.orientation == "level"
    page = open_page(browser, app)
    try:
        page.wait_for_function(f"!!window.__viserMutable.nodeRefFromName[{SPOON_NODE!r}]", timeout=30000)
        names = node_names(page)
        spheres = {f"/obstacles/{uid}/sphere" for uid, _ in app.session.obstacle_items()}
        assert len(spheres) == 22 and spheres <= names, "the patient's spheres are not all in the page"
        assert {ARM_NODE, SPOON_NODE, "/props/table", "/props/plate"} <= names
        assert [ob.label for ob in app.session.sim.latest.obstacles][:3] == ["cranium_front", "cranium_back", "face"]
        dismiss_notifications(page)
        set_number(page, "influence distance [m]", 0.05)  # only the pairs near contact: the spoon at the lips
        # The spoon on its way up, near the mouth, for the picture.
        mouth = patient.mouth_point()
        page.get_by_text("tool held level").first.scroll_into_view_if_needed()  # the status back in view
        wait_until(
            lambda: np.linalg.norm(app.session.sim.latest.main.x_d - mouth) < 0.05, 30, "the bowl near the mouth"
        )
        page.mouse.move(200, 200)
        time.sleep(0.5)
        png = shots / "feeding.png"
        page.screenshot(path=str(png))
        dark, orange = pixel_counts(png)
        assert dark > 2000, f"arm not drawn: {dark} dark pixels"
        assert orange > 20000, f"patient not drawn: {orange} orange pixels"
        pub = app.session.sim.latest
        assert pub.main.error < 0.005 and pub.stats.max_tilt < np.radians(2.0)
        assert pub.main.collisions == 0 and pub.main.d.min() > 0.0

        # The dropdown to a scene of the flange arm: the core and the drawn arm are rebuilt.
        choose(page, "preset scene", "paper-6.2")
        click_button(page, "Load preset")
        wait_until(
            lambda: app.session.core.robot.tool == "flange" and app.session.sim.latest.main.t > 0.1,
            20,
            "the flange arm",
        )
        page.wait_for_function(f"!window.__viserMutable.nodeRefFromName[{SPOON_NODE!r}]", timeout=30000)
        page.wait_for_function(f"!!window.__viserMutable.nodeRefFromName[{ARM_NODE!r}]", timeout=30000)
        page.wait_for_function("!window.__viserMutable.nodeRefFromName['/props/plate']", timeout=10000)
        assert "the arm now carries the flange" in app.session.panel.message.content
        assert len(app.session.sim.latest.obstacles) == 1 and app.session.sim.status.failure is None
        # and back: the spoon again, the patient, the scene's start
        choose(page, "preset scene", "feeding")
        click_button(page, "Load preset")
        wait_until(
            lambda: app.session.core.robot.tool == "spoon" and app.session.sim.latest.main.t > 0.1, 20, "the spoon arm"
        )
        page.wait_for_function(f"!!window.__viserMutable.nodeRefFromName[{SPOON_NODE!r}]", timeout=30000)
        wait_until(
            lambda: len(app.session.sim.latest.obstacles) == 22 and app.session.sim.latest.main.d.shape[1] == 22,
            10,
            "patient",
        )
        assert app.session.sim.alive and app.session.sim.status.failure is None
    finally:
        page.close()
