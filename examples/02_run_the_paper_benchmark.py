"""The paper's section 6.2 on the LWA4: one point obstacle, the tip along a 0.4 m line.

python examples/02_run_the_paper_benchmark.py
"""

from __future__ import annotations

from robot import api


def main(duration: float = 8.7) -> api.Result:
    robot = api.load_robot("lwa4", geometry="paper")  # the paper's four capsules
    scene = api.Scene(
        name="paper 6.2",
        obstacles=(api.sphere((0.0, -0.06, 0.6), 0.0),),
        task=api.line(direction=(-1.0, 0.0, 0.0), length=0.4, speed=0.06, ramp=1.0),
        method="escape-velocity",
        method_params=(("v_m", 20.0), ("length_scale", 1.0)),
        duration=duration,
    )
    result = api.run(robot, scene)
    cols = result.columns()
    print(f"largest tracking error {1000 * cols['error'].max():.3f} mm")
    print(f"upper arm's least clearance {1000 * cols['link_min_upper_arm'].min():.1f} mm")
    return result


if __name__ == "__main__":
    main()
