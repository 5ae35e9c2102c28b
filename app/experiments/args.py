"""Options of ``lwa4-avoid run``: light to import (``run --help`` loads no model)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from app.core import robot_arg
from app.experiments.specs import CLEARANCE_MM, EXPERIMENTS, LINE_PEAK_SPEED, READINGS, V_REF_GRID
from robot.objectives import METHODS
from robot.params import param


def _float_list(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in str(text).split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def _str_list(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in str(text).split(",") if x.strip())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lwa4-avoid run``; every default is the paper's value."""
    parser.add_argument(
        "experiment",
        choices=(*EXPERIMENTS, "all", "arms", "scene"),
        help="which experiment to run (arms: the 6.2 benchmark and the feeding scene on --robot; "
        "scene PATH: a scene file)",
    )
    parser.add_argument("path", nargs="?", type=Path, default=None, help="scene: the scene file (JSON)")
    robot_arg.add_argument(parser)
    parser.add_argument("--out", type=Path, default=None, help="output folder (default out/<experiment>)")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated time per run [s] (default: 6.1 10 s; line end + 2 s; moving-obstacle's approach 4 s; "
        "feeding two cycles, 21.9 s)",
    )
    parser.add_argument(
        "--vm",
        type=_float_list,
        default=None,
        help="escape velocity v_m [m/s], comma list for sweep-vm (default 20; sweep-vm 0.1,...,20; sweep-speed 5; "
        "feeding: each lambda's v_m matched to the 6.2 run's initial null-space speed)",
    )
    parser.add_argument(
        "--lambda",
        dest="lam",
        type=_float_list,
        default=None,
        help="length scale lambda of Eq. (18) [m] (default 1, the paper's exp(-d) with d in m; "
        "sweep-lambda 1,0.3,...,0.001; moving-obstacle 1,0.1: the first for its step runs; feeding 1,0.1)",
    )
    parser.add_argument(
        "--speed",
        type=_float_list,
        default=None,
        help=f"cruise speed of the line [m/s], at most {LINE_PEAK_SPEED:g} (default 0.06; sweep-speed "
        "0.06,0.24,0.48); not for planar-two-obstacles, which holds the tip",
    )
    parser.add_argument(
        "--method",
        type=_str_list,
        default=None,
        help=f"objective(s) from {', '.join(METHODS)} (default: all four in 6.1, escape-velocity elsewhere)",
    )
    parser.add_argument("--kp", type=float, default=param("kp").default, help="K_p [1/s^2] (paper 200)")
    parser.add_argument("--kv", type=float, default=param("kv").default, help="K_v [1/s] (paper 200)")
    parser.add_argument("--kn", type=float, default=param("kn").default, help="K_N [1/s] (paper 170)")
    parser.add_argument("--dt", type=float, default=param("dt").default, help="fixed step [s] (default 1 kHz)")
    parser.add_argument("--compensation", choices=("gravity", "full"), default="gravity", help="N of Eq. (11)")
    parser.add_argument(
        "--reading",
        choices=tuple(READINGS),
        default="paper",
        help="paper: as the paper ran it (no limits in the controller, the paper's capsules; the default); "
        "arm: the arm's limits ranked above the obstacles, geometry fitted to the drawn arm with "
        "self-collision pairs. The four options below override it one by one",
    )
    parser.add_argument(
        "--limit-avoidance",
        choices=("on", "off"),
        default=None,
        help="the arm's position, speed and torque limits ranked above the obstacles in the controller "
        "(default: the reading's; paper: off)",
    )
    parser.add_argument(
        "--joint-limits",
        choices=("flag", "clamp"),
        default=None,
        help="what the plant does at a position limit (default: the reading's, flag)",
    )
    parser.add_argument(
        "--torque-limits",
        choices=("flag", "saturate"),
        default=None,
        help="what the plant does past an effort limit (default: the reading's, flag)",
    )
    parser.add_argument(
        "--geometry",
        choices=("paper", "fitted"),
        default=None,
        help="collision geometry: the paper's four capsules, or fitted to the drawn arm with "
        "self-collision pairs (default: the reading's; paper: paper)",
    )
    parser.add_argument(
        "--vref",
        type=_float_list,
        default=V_REF_GRID,
        help="sweep-lambda: escape speeds at link two's initial clearance searched for the Fig. 16 threshold [m/s]",
    )
    parser.add_argument(
        "--clearance-mm", type=float, default=CLEARANCE_MM, help="sweep-lambda: clearance that counts as kept [mm]"
    )
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes for sweeps")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
