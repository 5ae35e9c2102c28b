"""Command line: ``lwa4-avoid {serve,run,bench}``.

Each subcommand lives in its own module, which provides ``add_arguments(parser)`` and
``main(args) -> int``; this file only wires them. Bad parameters end with a clear message
and exit status 2, a diverged simulation or a file-system error with its message and status
1, Ctrl+C with status 130: never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from robot.errors import InvalidParameter, SimulationDiverged

SUBCOMMANDS = {
    "serve": ("app.server", "interactive viser server (http://127.0.0.1:8080)"),
    "run": ("app.experiments", "run one of the paper's experiments headless"),
    "bench": ("app.bench", "time one control step against the raw Pinocchio/coal kernel floor"),
    "soak": ("app.soak", "long run under a seeded random walk of obstacles: NaN, memory, buffer and error checks"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lwa4-avoid",
        description="Null-space obstacle avoidance on a 7-DoF Schunk LWA4: interactive server, "
        "paper experiments and benchmark.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        module = importlib.import_module(module_name)
        module.add_arguments(p)
        p.set_defaults(_main=module.main)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._main(args) or 0)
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
