"""Per-client sessions in headless Chromium: two tabs, two sandboxes; a third tab over the cap.

Needs Debian's Chromium at /usr/bin/chromium (skipped without it unless ``CI`` is set), like
tests/test_browser.py, whose helpers it uses.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_browser import ARGS, CHROMIUM, OBSTACLE_NODE, VIEWPORT, open_page, pytestmark, set_number  # noqa: F401
from waiting import wait_until

from app.core.settings import ServeOptions, Settings
from app.server import App
from app.sessions import SessionOptions

WORLD_POSITION_JS = """([name]) => {
  const r = window.__viserMutable.nodeRefFromName[name], o = r.current || r;
  const v = new o.position.constructor(); o.getWorldPosition(v); return v.toArray();
}"""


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
def per_client(robot: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[App]:
    exports = str(tmp_path_factory.mktemp("exports"))
    app = App(
        ServeOptions(port=0, export_dir=exports, settings=Settings(task="loop")),
        robot,
        SessionOptions("per-client", max_sessions=2),
    ).start()
    yield app
    assert app.close(timeout=2.0)


def test_two_tabs_two_sandboxes_and_a_third_is_told_the_server_is_full(
    per_client: App, browser: Any, tmp_path: Path
) -> None:
    first, second = open_page(browser, per_client), open_page(browser, per_client)
    third = None
    try:
        wait_until(lambda: len(per_client.sessions()) == 2, 20, "a session per tab")
        s_a, s_b = per_client.sessions()
        x0 = s_a.obstacle_items()[0][1].centre[0]
        assert s_b.obstacle_items()[0][1].centre[0] == x0  # both start from the scene's obstacle
        wait_until(lambda: s_a.sim.latest.main.t > 0.5 and s_b.sim.latest.main.t > 0.5, 20, "both running")
        p_first = np.array(first.evaluate(WORLD_POSITION_JS, [OBSTACLE_NODE]))
        p_second = np.array(second.evaluate(WORLD_POSITION_JS, [OBSTACLE_NODE]))

        # The first tab sets its obstacle 0.25 m further in x through its own panel.
        x_new = round(x0 + 0.25, 3)
        moved = lambda: any(s.sim.latest.obstacles[0].centre[0] == x_new for s in (s_a, s_b))  # noqa: E731
        set_number(first, "obstacle x [m]", x_new, moved)
        mine, other = (s_a, s_b) if s_a.sim.latest.obstacles[0].centre[0] == x_new else (s_b, s_a)
        wait_until(
            lambda: np.isclose(mine.sim.latest.main.obstacle_centres[0][0], x_new, atol=1e-3), 10, "the arm sees it"
        )
        wait_until(
            lambda: np.abs(np.array(first.evaluate(WORLD_POSITION_JS, [OBSTACLE_NODE])) - p_first).max() > 0.2,
            10,
            "the first tab's obstacle drawn where it was put",
        )
        time.sleep(0.5)
        # The other tab's session, its arm's simulation and its drawn obstacle are untouched.
        assert other.obstacle_items()[0][1].centre[0] == x0
        assert other.sim.latest.obstacles[0].centre[0] == x0
        assert np.isclose(other.sim.latest.main.obstacle_centres[0][0], x0, atol=1e-12)
        assert np.allclose(second.evaluate(WORLD_POSITION_JS, [OBSTACLE_NODE]), p_second, atol=1e-9)
        assert other.sim.alive and other.sim.status.failure is None

        # A third tab: over the cap of 2, it reads why it gets no simulation.
        third = browser.new_page(viewport=VIEWPORT)
        third.goto(f"http://127.0.0.1:{per_client.port}/")
        third.get_by_text("This server is full").first.wait_for(timeout=30000)
        assert per_client.refused >= 1 and len(per_client.sessions()) == 2
        third.screenshot(path=str(tmp_path / "full.png"))
    finally:
        for page in (first, second, third):
            if page is not None and not page.is_closed():
                page.close()
    wait_until(lambda: not per_client.sessions(), 20, "every tab's session freed")
