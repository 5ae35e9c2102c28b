"""A run's results as columns: a pandas DataFrame when pandas is installed, else a dict of arrays.

python examples/06_results_as_a_table.py
"""

from __future__ import annotations

from robot import api


def main(duration: float = 2.0) -> dict[str, object]:
    robot = api.load_robot("lwa4")
    scene = api.Scene(obstacles=(api.sphere((0.0, -0.06, 0.6), 0.02),), task=api.hold(), duration=duration)
    result = api.run(robot, scene)
    columns = result.columns()
    try:
        frame = result.dataframe()
        print(frame[["t", "error", "link_min_upper_arm"]].describe())
    except ImportError:  # pandas is optional
        print({name: (float(col.min()), float(col.max())) for name, col in columns.items() if name.startswith("link")})
    return dict(columns)


if __name__ == "__main__":
    main()
