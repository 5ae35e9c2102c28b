"""Command line: ``lwa4-avoid {serve,run,bench,soak,compile,gallery}``.

Each subcommand names the module of its argument definitions (``add_arguments(parser)``) and
the module of its ``main(args) -> int``; this file only wires them, and imports a subcommand's
modules only when that subcommand is given. ``lwa4-avoid --help`` imports none of them; no
subcommand's argument module imports viser or Pinocchio, so each ``--help`` stays light too
(the heavy modules load inside ``main``).

Bad parameters end with a clear message and exit status 2, a diverged simulation or a
file-system error with its message and status 1, Ctrl+C with status 130: never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from robot.errors import InvalidParameter, SimulationDiverged


@dataclass(frozen=True)
class Subcommand:
    """Where a subcommand lives."""

    main: str
    """Module with ``main(args) -> int`` (imported only to run it)."""
    help: str
    """One line for ``--help``."""
    arguments: str | None = None
    """Module with ``add_arguments(parser)``, light to import (default: ``main``)."""


SUBCOMMANDS: dict[str, Subcommand] = {
    "serve": Subcommand("app.server", "interactive viser server (http://127.0.0.1:8080)", "app.core.serve_args"),
    "run": Subcommand("app.experiments", "run one of the paper's experiments headless", "app.experiments.args"),
    "bench": Subcommand(
        "app.bench", "time one control step against the Pinocchio calls it makes (the floor)", "app.bench_args"
    ),
    "soak": Subcommand(
        "app.soak", "long run under a seeded random walk of obstacles: NaN, memory, buffer and error checks"
    ),
    "compile": Subcommand("app.compile", "compile the step's kernels ahead of time into the user cache folder"),
    "gallery": Subcommand("app.gallery", "record the paper's scenes for playback: a static site (static/ or --out)"),
    "study": Subcommand(
        "app.study", "Monte-Carlo study over seeded scenes on Dask: success rates, paired tests", "app.study.args"
    ),
}


def build_parser(commands: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser, with the arguments of ``commands`` (default: every subcommand's).

    Subcommands not in ``commands`` are listed with their help line but their modules are not
    imported.
    """
    parser = argparse.ArgumentParser(
        prog="lwa4-avoid",
        description="Null-space obstacle avoidance on a 7-DoF Schunk LWA4: interactive server, "
        "paper experiments, benchmark and soak test.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, command in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=command.help, description=command.help)
        if commands is None or name in commands:
            importlib.import_module(command.arguments or command.main).add_arguments(p)
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (the first word that is not an option), if any."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command_of(argv)
    parser = build_parser([command] if command in SUBCOMMANDS else [])
    args = parser.parse_args(argv)
    try:
        run = importlib.import_module(SUBCOMMANDS[args.command].main).main
        return int(run(args) or 0)
    except InvalidParameter as exc:
        parser.exit(2, f"lwa4-avoid {args.command}: error: {exc}\n")
    except SimulationDiverged as exc:
        parser.exit(1, f"lwa4-avoid {args.command}: simulation diverged: {exc}\n")
    except KeyboardInterrupt:
        parser.exit(130, f"lwa4-avoid {args.command}: interrupted\n")
    except OSError as exc:  # an output folder that is a file, no permission, disk full
        parser.exit(1, f"lwa4-avoid {args.command}: error: {exc}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
