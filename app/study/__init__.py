"""A Monte-Carlo study over thousands of scenes, on Dask: ``lwa4-avoid study``.

How often does each method keep every link clear, track the task and stay inside the arm's
limits? Seeded scenes in three families (:mod:`~app.study.scenes`), every method with fixed
parameters (:mod:`~app.study.methods`), one run's metrics (:mod:`~app.study.metrics`), batches
of scenes as Dask tasks streamed to Parquet (:mod:`~app.study.engine`, :mod:`~app.study.store`),
the statistics (:mod:`~app.study.stats`, :mod:`~app.study.report`) and the figures
(:mod:`~app.study.figures`); :mod:`~app.study.args` holds the options (light) and
:mod:`~app.study.cli` wires them.
"""

from __future__ import annotations

import argparse


def main(args: argparse.Namespace) -> int:
    """``lwa4-avoid study`` (everything heavy loads here, so ``study --help`` stays light)."""
    from app.study.cli import main as study_main

    return study_main(args)


__all__ = ["main"]
