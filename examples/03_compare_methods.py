"""Every method of the paper on the same arm and scene: the Panda passing a sphere.

python examples/03_compare_methods.py
"""

from __future__ import annotations

from dataclasses import replace

from robot import api

GAINS = {"reciprocal": (("gain", 0.01),), "min-distance": (("gain", 1.0),), "squared-distance": (("gain", 5.0),)}
"""Baseline gains (the escape velocity's parameters are the scene's)."""


def main(duration: float = 4.0) -> dict[str, float]:
    robot = api.load_robot("panda")
    scene = api.Scene(
        obstacles=(api.sphere((0.1, -0.25, 0.55), 0.05),),
        task=api.line(direction=(0.0, 1.0, 0.0), length=0.15, speed=0.05, ramp=0.5),
        method="escape-velocity",
        method_params=(("v_m", 1.0), ("length_scale", 0.1)),
        controller=(("limits", "on"),),
        duration=duration,
    )
    least = {}
    for method in ("escape-velocity", *GAINS):
        run = scene if method == "escape-velocity" else replace(scene, method=method, method_params=GAINS[method])
        result = api.run(robot, run)
        least[method] = float(result.arrays["link_min"].min())
        print(f"{method:18s} least clearance {1000 * least[method]:6.1f} mm, "
              f"tracking error {1000 * result.arrays['error'].max():.2f} mm")  # fmt: skip
    return least


if __name__ == "__main__":
    main()
