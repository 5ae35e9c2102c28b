"""Options of ``lwa4-avoid bench``: light to import (``bench --help`` loads no model)."""

from __future__ import annotations

import argparse
from pathlib import Path

from app.core import robot_arg
from robot.objectives import METHODS

DEFAULT_OBSTACLES = (1, 10, 100)
"""Obstacle counts timed by default."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--steps", type=int, default=5000, help="timed steps per case (default 5000)")
    parser.add_argument("--warmup", type=int, default=500, help="untimed steps first (default 500)")
    parser.add_argument(
        "--obstacles", type=int, nargs="+", default=list(DEFAULT_OBSTACLES), help="obstacle counts (default 1 10 100)"
    )
    parser.add_argument(
        "--objectives",
        "--method",
        nargs="+",
        choices=sorted(METHODS),
        default=list(METHODS),
        help="methods (default all, cbf-qp included)",
    )
    parser.add_argument("--arms", type=int, nargs="+", choices=(1, 2), default=[1, 2], help="1 and/or 2 (compare mode)")
    parser.add_argument("--seed", type=int, default=0, help="obstacle placement seed")
    parser.add_argument(
        "--server-core", action="store_true", help="also time the server's SimCore.step (compare mode, two arms)"
    )
    parser.add_argument(
        "--limit-avoidance",
        choices=("off", "on"),
        default="off",
        help="time the step with the arm's limits in the controller (default off: the paper's controller)",
    )
    parser.add_argument(
        "--geometry", choices=("paper", "fitted"), default="paper", help="collision geometry (default: the paper's)"
    )
    robot_arg.add_argument(parser)
    parser.add_argument("--no-paper-run", action="store_true", help="skip timing the section 6.2 run")
    parser.add_argument("--cold-start", action="store_true", help="also time a fresh process's first step")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the figures as JSON")
