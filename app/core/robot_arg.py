"""The ``--robot lwa4|panda|xarm7|PATH.urdf`` flag, light to import (``--help`` loads no model).

:func:`add_argument` adds the flag to a parser; :func:`load` turns its value into a
:class:`robot.model.RobotModel` (Pinocchio and :mod:`robot.arms` are imported only then).
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from robot.model import RobotModel

NAMES = ("lwa4", "panda", "xarm7")
"""Arms known by name (``robot.arms.ROBOTS``; checked equal by the tests)."""
DEFAULT = "lwa4"


def robot_value(text: str) -> str:
    """A known arm's name or a path ending in ``.urdf``."""
    value = str(text).strip()
    if value in NAMES or value.endswith(".urdf"):
        return value
    raise argparse.ArgumentTypeError(f"expected one of {', '.join(NAMES)} or a PATH.urdf, got {text!r}")


def add_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--robot`` (default ``lwa4``)."""
    parser.add_argument(
        "--robot",
        type=robot_value,
        default=DEFAULT,
        metavar="lwa4|panda|xarm7|PATH.urdf",
        help="the arm (default lwa4, the paper's; panda and xarm7 need the extra 'robots'; a URDF path: "
        "the tracked point is the chain's last link, collision geometry fitted to its visual meshes)",
    )


def is_lwa4(args: argparse.Namespace) -> bool:
    """Whether the parsed flags ask for the paper's arm (also when the parser has no ``--robot``)."""
    return str(getattr(args, "robot", DEFAULT)) == DEFAULT


def load(name: str, geometry: str = "fitted") -> RobotModel:
    """Load the arm ``--robot`` names (see :func:`robot.arms.load_arm`).

    Raises:
        robot.errors.InvalidParameter: the arm cannot be used, and why.
    """
    from robot import arms

    return arms.load_arm(name, geometry)  # type: ignore[arg-type]
