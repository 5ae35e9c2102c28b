"""Load an arm and read what the simulator knows about it: joints, limits, collision primitives.

python examples/01_load_a_robot.py [lwa4|panda|xarm7|PATH.urdf]
"""

from __future__ import annotations

import sys

import numpy as np

from robot import api


def main(name: str = "lwa4") -> dict[str, object]:
    robot = api.load_robot(name)
    model = robot.model
    info = {
        "arm": robot.arm,
        "joints": model.nv,
        "lower_deg": np.degrees(model.lowerPositionLimit).round(1).tolist(),
        "upper_deg": np.degrees(model.upperPositionLimit).round(1).tolist(),
        "speed_limit_rad_s": model.velocityLimit.round(3).tolist(),
        "primitives": len(robot.collision),
        "self_pairs": len(robot.collision.self_pairs),
        "links": list(robot.collision.groups),
    }
    for key, value in info.items():
        print(f"{key:18s} {value}")
    return info


if __name__ == "__main__":
    main(*sys.argv[1:2])
