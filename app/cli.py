"""Command line: ``lwa4-avoid {serve,run,bench}``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lwa4-avoid",
        description="Null-space obstacle avoidance on a 7-DoF Schunk LWA4: interactive server, "
        "paper experiments and benchmark.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("serve", help="interactive viser server (http://127.0.0.1:8080)")
    sub.add_parser("run", help="run one of the paper's experiments headless")
    sub.add_parser("bench", help="time one control step against the raw kernel floor")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    parser.error(f"'{args.command}' is not implemented yet")
    return 2


if __name__ == "__main__":
    sys.exit(main())
