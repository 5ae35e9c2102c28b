"""A scene as a file: build it in Python, save it, load it back, run it (also: lwa4-avoid run scene PATH).

python examples/05_scene_file.py [out.json]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from robot import api


def main(path: str | None = None, duration: float = 3.0) -> api.Scene:
    scene = api.Scene(
        name="moving rail",
        robot="xarm7",
        obstacles=(
            api.capsule((0.25, -0.3, 0.45), (0.25, 0.3, 0.45), 0.02),  # a rail across the arm
            api.sphere((0.5, -0.2, 0.4), 0.04, api.motion("sinusoid", amplitude=(0.0, 0.1, 0.0), frequency=0.25)),
        ),
        task=api.line(direction=(0.0, 1.0, 0.0), length=0.1, speed=0.05, ramp=0.5, loop=True),
        method="escape-velocity",
        method_params=(("v_m", 1.0), ("length_scale", 0.1)),
        controller=(("limits", "on"),),
        duration=duration,
    )
    out = Path(path) if path else Path(tempfile.mkdtemp()) / "moving-rail.json"
    api.save_scene(scene, out)
    again = api.load_scene(out)
    assert again == scene  # the file holds the whole scene
    result = api.run(api.load_robot(again.robot), again)
    print(f"{out}: {len(again.obstacles)} obstacles; least clearance {1000 * result.arrays['link_min'].min():.1f} mm")
    return again


if __name__ == "__main__":
    main(*sys.argv[1:2])
