"""Every script under examples/ runs (short durations) and does what it says."""

from __future__ import annotations

import importlib.util
import socket
import time
import urllib.request
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def example(name: str) -> ModuleType:
    path = next(EXAMPLES.glob(f"{name}_*.py"))
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_example_is_numbered_has_a_main_and_is_tested() -> None:
    names = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert [n[:3] for n in names] == [f"{k:02d}_" for k in range(1, len(names) + 1)]
    tested = {n[5:7] for n in globals() if n.startswith("test_") and n[5:7].isdigit()}
    assert tested == {n[:2] for n in names}
    for n in names:
        assert callable(getattr(example(n[:2]), "main", None)), n


def test_01_load_a_robot() -> None:
    info: dict[str, Any] = example("01").main("xarm7")
    assert info["joints"] == 7 and info["primitives"] == 15
    assert info["upper_deg"][3] == pytest.approx(np.degrees(3.927), abs=0.05)  # joint4's URDF limit


def test_02_run_the_paper_benchmark() -> None:
    result = example("02").main(duration=0.3)
    assert result.summary["steps"] == 300 and result.summary["collisions"] == 0
    assert result.arrays["error"].max() < 1e-3


def test_03_compare_methods() -> None:
    least = example("03").main(duration=0.2)
    assert set(least) == {"escape-velocity", "reciprocal", "min-distance", "squared-distance"}
    assert all(d > 0.0 for d in least.values())


def test_04_your_urdf() -> None:
    result = example("04").main(duration=0.5)
    assert result.summary["steps"] == 500 and result.arrays["error"][-1] < 2e-3


def test_05_scene_file(tmp_path: Path) -> None:
    scene = example("05").main(str(tmp_path / "rail.json"), duration=0.2)
    assert (tmp_path / "rail.json").is_file() and scene.robot == "xarm7" and len(scene.obstacles) == 2


def test_06_results_as_a_table() -> None:
    cols = example("06").main(duration=0.2)
    assert len(cols["t"]) == 200 and "link_min_upper_arm" in cols


def test_07_open_the_viewer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # the scene file goes to ./out/exports
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = example("07").main("panda", port=port, block=False)
    try:
        deadline, page = time.monotonic() + 90.0, ""
        while time.monotonic() < deadline and proc.poll() is None and not page:
            try:
                page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2).read().decode()
            except OSError:
                time.sleep(0.5)
        assert proc.poll() is None, "the server stopped"
        assert "<html" in page.lower()
        assert (tmp_path / "out" / "exports" / "viewer-example.json").is_file()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
