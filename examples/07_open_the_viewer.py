"""Open the page on an arm and a scene (lwa4-avoid serve in a child process); Ctrl+C stops it.

python examples/07_open_the_viewer.py [panda]
"""

from __future__ import annotations

import subprocess
import sys

from robot import api


def main(name: str = "panda", port: int = 8080, block: bool = True) -> subprocess.Popen[bytes]:
    scene = api.Scene(
        name="viewer-example",
        robot=name,
        obstacles=(api.sphere((0.35, -0.25, 0.45), 0.06),),
        task=api.line(start=(0.3, -0.1, 0.5), direction=(0.0, 1.0, 0.0), length=0.2, speed=0.05, loop=True),
    )
    print(f"open http://127.0.0.1:{port}/ (Ctrl+C to stop)")
    return api.view(name, scene, port=port, block=block)


if __name__ == "__main__":
    main(*sys.argv[1:2])
