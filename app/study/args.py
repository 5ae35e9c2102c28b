"""Options of ``lwa4-avoid study``: light to import (``study --help`` loads no model, numpy or Dask)."""

from __future__ import annotations

import argparse
from pathlib import Path

FAMILY_NAMES = ("spheres", "planar", "feeding")
"""The families (:data:`app.study.scenes.FAMILIES`, repeated here so that ``--help`` stays light;
``tests/test_study.py`` holds them equal)."""
DEFAULT_SCENES = 200
"""Scenes per family of the default study."""
DEFAULT_BATCH = 5
"""Scenes per Dask task."""
QUICK_SCENES, QUICK_DURATION = 3, 2.0
"""``--quick``: scenes per family and simulated time per run [s]."""
DEFAULT_OUT, QUICK_OUT = Path("docs/study"), Path("out/study-quick")
"""Output folders of the default study and of ``--quick``."""


def _names(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in str(text).split(",") if x.strip())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lwa4-avoid study``."""
    parser.add_argument("--seed", type=int, default=0, help="seed of the scene generator (default 0)")
    parser.add_argument(
        "--scenes", type=int, default=None, help=f"scenes per family (default {DEFAULT_SCENES}; --quick {QUICK_SCENES})"
    )
    parser.add_argument(
        "--families",
        type=_names,
        default=None,
        help=f"comma list of families among {','.join(FAMILY_NAMES)} (default all)",
    )
    parser.add_argument(
        "--methods",
        type=_names,
        default=None,
        help="comma list of methods (default every method: ev-lambda-1, ev-lambda-0.1 and every other "
        "objective of robot.objectives.METHODS)",
    )
    parser.add_argument(
        "--skip",
        type=_names,
        default=None,
        help="comma list of METHOD:FAMILY pairs not run (a method too slow for a family), e.g. cbf-qp:feeding",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help=f"simulated time per run [s] (default: the parameter table's duration; --quick {QUICK_DURATION:g})",
    )
    parser.add_argument(
        "--batch-size", type=int, default=DEFAULT_BATCH, help=f"scenes per task (default {DEFAULT_BATCH})"
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="worker processes of the embedded cluster (default: one per core)"
    )
    parser.add_argument(
        "--scheduler",
        default=None,
        help="tcp://HOST:PORT of an existing Dask scheduler (default: an embedded LocalCluster)",
    )
    parser.add_argument(
        "--timeout", type=float, default=10.0, help="time allowed to reach --scheduler [s] (default 10)"
    )
    parser.add_argument(
        "--out", type=Path, default=None, help=f"study folder (default {DEFAULT_OUT}; --quick {QUICK_OUT})"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK_SCENES} scenes per family, every method, {QUICK_DURATION:g} s each (tests, CI)",
    )
    parser.add_argument("--fresh", action="store_true", help="discard the batches already in --out (else: resume)")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
