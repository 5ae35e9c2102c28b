"""Ranges of the page and of the server's flags, as narrowings of the parameter table.

The library accepts every value of :mod:`robot.params`; the page's sliders (and the flags of
``lwa4-avoid serve``, which set the same fields) accept less. Each narrower range here is a
:meth:`robot.params.Param.narrow` of its table row, so the unit and the default come from the
table and no range is a second literal.
"""

from __future__ import annotations

from robot.params import Param, param

RANGES: dict[str, Param] = {
    "v_m": param("v_m").narrow(0.0, 100.0),
    "length_scale": param("length_scale").narrow(0.005, 2.0),
    "match_distance": param("match_distance").narrow(0.01, 0.5),
    "kp": param("kp").narrow(1.0, 20000.0),
    "kv": param("kv").narrow(1.0, 5000.0),
    "kn": param("kn").narrow(0.0, 5000.0),
    "damping": param("damping").narrow(0.0, 0.5),
    "task_speed": param("task_speed").narrow(0.01, 0.5),
    "cbf_k1": param("cbf_k1").narrow(1.0, 200.0),
    "cbf_k2": param("cbf_k2").narrow(1.0, 10000.0),
    "d_safe": param("d_safe").narrow(0.0, 0.2),
    "cbf_influence": param("cbf_influence").narrow(0.05, 1.0),
}
"""Every numeric live setting: the page's sliders clamp to these. The gain ranges deliberately
include unstable values (e.g. Kv > ~2000 1/s at dt = 1 ms): the loop then stops with
SimulationDiverged and the page offers a reset."""

OBSTACLE_COORDINATE = param("obstacle_coordinate").narrow(-5.0, 5.0)
"""One coordinate of an obstacle centre on the page [m]."""
OBSTACLE_RADIUS = param("obstacle_radius").narrow(0.0, 0.5)
"""Radius of an obstacle on the page [m] (0 = a point obstacle, as in the paper)."""
