"""Your own arm from a URDF: a 7-joint arm written from a DH table, loaded, and run.

The collision geometry is fitted to the URDF's visuals; the limits come from its <limit> tags.

    python examples/04_your_urdf.py [PATH.urdf]
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path

from robot import api

D = (0.36, 0.0, 0.42, 0.0, 0.4, 0.0, 0.126)
ALPHA = (-math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, math.pi / 2, 0.0)
"""Standard DH of a KUKA LBR iiwa 14 (a = 0)."""


def dh_urdf(path: Path) -> Path:
    """A URDF of the DH table: joint i+1 sits at Tz(d_i) Rx(alpha_i) in link i; cylinders drawn."""
    visual = '<visual><geometry><cylinder radius="0.06" length="0.12"/></geometry></visual>'
    inertial = (
        '<inertial><mass value="2"/><inertia ixx="0.02" iyy="0.02" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
    )
    parts = [f'<link name="base">{visual}{inertial}</link>']
    for i in range(7):
        xyz, rpy = ("0 0 0", "0 0 0") if i == 0 else (f"0 0 {D[i - 1]}", f"{ALPHA[i - 1]} 0 0")
        parent = "base" if i == 0 else f"link{i}"
        parts.append(f'<link name="link{i + 1}">{visual}{inertial}</link>')
        parts.append(
            f'<joint name="joint{i + 1}" type="revolute"><parent link="{parent}"/><child link="link{i + 1}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="0 0 1"/>'
            '<limit lower="-2.9" upper="2.9" velocity="1.5" effort="150"/></joint>'
        )
    parts.append('<link name="flange"/>')
    parts.append(f'<joint name="flange_joint" type="fixed"><parent link="link7"/><child link="flange"/>'
                 f'<origin xyz="0 0 {D[6]}"/></joint>')  # fmt: skip
    path.write_text('<robot name="dh_arm">' + "".join(parts) + "</robot>")
    return path


def main(urdf: str | None = None, duration: float = 3.0) -> api.Result:
    path = Path(urdf) if urdf else dh_urdf(Path(tempfile.mkdtemp()) / "dh_arm.urdf")
    robot = api.load_robot(path, tool_frame="flange", q0={"joint2": 0.6, "joint4": -1.2, "joint6": 0.8})
    print(f"{robot.arm}: {robot.nv} joints, {len(robot.collision)} primitives, reach {robot.reach:.3f} m")
    scene = api.Scene(
        obstacles=(api.sphere((0.3, 0.25, 0.9), 0.05),),
        task=api.line(direction=(0.0, 1.0, 0.0), length=0.1, speed=0.05, ramp=0.5),
        method="escape-velocity",
        method_params=(("v_m", 1.0), ("length_scale", 0.1)),
        controller=(("limits", "on"),),
        duration=duration,
    )
    result = api.run(robot, scene)
    print(f"tracking error at the end {1000 * result.arrays['error'][-1]:.3f} mm")
    return result


if __name__ == "__main__":
    main(*sys.argv[1:2])
