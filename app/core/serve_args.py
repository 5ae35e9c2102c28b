"""The flags of ``lwa4-avoid serve``, defined without importing the server or the simulation.

``lwa4-avoid serve --help`` reads only this module (the parameter table, the objective names
and the scene names): viser and Pinocchio are imported when the server runs, not when its
help is printed. :func:`app.server.options_from_args` turns the parsed flags into validated
options.
"""

from __future__ import annotations

import argparse

from app.core import robot_arg
from app.core.ranges import RANGES
from app.core.scenes import SCENES
from app.core.tasks import TASKS
from app.scene_file_gui import scene_value
from robot.objectives import METHODS, EscapeVelocity

CLI_FLAGS = {
    "v_m": "--v-m",
    "length_scale": "--lambda",
    "match_distance": "--match-distance",
    "kp": "--kp",
    "kv": "--kv",
    "kn": "--kn",
    "damping": "--damping",
    "task_speed": "--task-speed",
}
"""Flag of every numeric live setting."""
COMPENSATIONS = ("gravity", "full")
"""Choices of N of Eq. (11) (validated again by ``robot.controller.ControllerParams``)."""
DEFAULT_MAX_SESSIONS = 4
"""Default ``--max-sessions``: one under the per-client sessions measured to run at real time
together on the project's shared 2-core machine under load (5; 7 when it was quieter:
``python -m app.server_bench --capacity``, docs/PERFORMANCE.md)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lwa4-avoid serve``."""
    baselines = tuple(m for m in METHODS if m != EscapeVelocity.name)
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=int, default=8080, help="TCP port (default 8080; 0 = any free port)")
    parser.add_argument(
        "--scene",
        type=scene_value,
        default="paper-6.2",
        metavar="|".join(sorted(SCENES)) + "|PATH.json",
        help="initial preset scene, or a scene file (docs/SCENES.md)",
    )
    parser.add_argument(
        "--method", choices=tuple(METHODS), default=EscapeVelocity.name, help="objective of the main arm"
    )
    parser.add_argument("--compare", choices=("off", *baselines), default="off", help="baseline run by the ghost arm")
    parser.add_argument("--task", choices=TASKS, default=None, help="task (default: the scene's)")
    parser.add_argument("--compensation", choices=COMPENSATIONS, default="gravity", help="N of Eq. (11)")
    robot_arg.add_argument(parser)
    parser.add_argument(
        "--geometry",
        choices=("fitted", "paper"),
        default="fitted",
        help="collision geometry: fitted to the drawn arm, with self-collision pairs (default), or the paper's capsules",
    )
    parser.add_argument(
        "--limit-avoidance",
        choices=("on", "off"),
        default="on",
        help="the arm's position, speed and torque limits ranked above the obstacles in the controller "
        "(default on; off: as the paper ran it)",
    )
    parser.add_argument(
        "--joint-limits", choices=("flag", "clamp"), default="flag", help="what the plant does at a position limit"
    )
    parser.add_argument(
        "--torque-limits", choices=("flag", "saturate"), default="flag", help="what the plant does past an effort limit"
    )
    for name, flag in CLI_FLAGS.items():
        row = RANGES[name]
        parser.add_argument(
            flag,
            dest=name,
            type=float,
            default=row.default,
            help=f"[{row.unit}] in [{row.lo:g}, {row.hi:g}] (default {row.default:g}): {row.doc}",
        )
    parser.add_argument(
        "--headless-steps",
        type=int,
        default=None,
        metavar="N",
        help="run N steps without a browser, print a JSON summary as the last line and exit",
    )
    parser.add_argument(
        "--fail-on",
        default=None,
        metavar="CRITERIA",
        help="with --headless-steps: exit 1 naming each broken criterion, comma-separated: "
        "collision, tracking-mm=<mm>, limits (e.g. collision,tracking-mm=5,limits)",
    )
    parser.add_argument(
        "--sessions",
        choices=("shared", "per-client"),
        default="shared",
        help="shared (default): one simulation, one person drives and every tab watches; "
        "per-client: each browser tab gets its own simulation, scene and controls",
    )
    parser.add_argument(
        "--max-sessions",
        type=int,
        default=DEFAULT_MAX_SESSIONS,
        metavar="N",
        help=f"per-client mode: most simulations at once (default {DEFAULT_MAX_SESSIONS}: what this kind of "
        "machine runs at real time together, docs/PERFORMANCE.md); a tab over it is told so",
    )
    parser.add_argument("--export-dir", default="out/exports", help="the only folder exports are written to")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
