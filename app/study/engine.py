"""The study on Dask distributed: batches of scenes as tasks, results streamed to Parquet.

By default an embedded :class:`distributed.LocalCluster` is started: one worker process per
core, one thread each (the step holds the GIL; processes run side by side). With a scheduler
address (``tcp://HOST:PORT``) the same batches go to an existing cluster, however it was
deployed (SSH, SLURM through dask-jobqueue, Kubernetes): its workers need this package
installed, nothing else.

Each task is one batch: ``batch_size`` consecutive scenes of one family, every method on each
(:func:`app.study.metrics.run_scenes`). Results are taken as they complete
(``distributed.as_completed``) and each batch is written at once as its own Parquet part
(:mod:`app.study.store`), so a study interrupted at any point resumes without redoing a
finished batch. A worker that dies mid-task (killed, out of memory) loses only its batch:
the scheduler reruns it on another worker (up to ``distributed.scheduler.allowed-failures``
deaths of the same task), and a task that raises is retried ``retries`` times. A scene's
content depends only on (seed, family, index), and the table is sorted at the end, so the
same seed gives the same table whatever the number of workers or the order of completion.
"""

from __future__ import annotations

import logging
import os
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from app.study import store
from app.study.methods import StudyMethod
from app.study.metrics import run_scenes
from robot.errors import InvalidParameter

RETRIES = 2
"""Reruns of a batch whose task raised (a worker's death is rerun by the scheduler itself)."""


@dataclass(frozen=True)
class StudyConfig:
    """What a study runs: everything its table depends on (written to ``study.json``)."""

    seed: int
    scenes: int
    """Scenes per family."""
    families: tuple[str, ...]
    methods: tuple[str, ...]
    """Method labels (:mod:`app.study.methods`)."""
    duration: float
    """Simulated time of each run [s]."""
    dt: float
    """Step [s]."""
    batch_size: int
    """Scenes per task."""
    skip: tuple[tuple[str, str], ...] = ()
    """``(method, family)`` pairs not run (a method too slow for a family's budget)."""

    def as_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["families"], d["methods"] = list(self.families), list(self.methods)
        d["skip"] = [list(p) for p in self.skip]
        return d

    def methods_of(self, family: str) -> tuple[str, ...]:
        """The methods run on ``family``'s scenes."""
        return tuple(m for m in self.methods if (m, family) not in self.skip)

    def runs(self) -> int:
        """(Scene, method) runs of the whole study."""
        return self.scenes * sum(len(self.methods_of(f)) for f in self.families)

    def batches(self) -> list[tuple[str, str, tuple[int, ...]]]:
        """``(key, family, scene indices)`` of every batch, family by family."""
        out = []
        for family in self.families:
            for start in range(0, self.scenes, self.batch_size):
                indices = tuple(range(start, min(start + self.batch_size, self.scenes)))
                out.append((store.batch_key(family, start), family, indices))
        return out


@dataclass(frozen=True)
class EngineReport:
    """How a study ran."""

    workers: int
    """Worker processes (threads, for an external cluster) that took part."""
    batches_run: int
    """Batches run now (the others were already in the folder)."""
    batches_total: int
    wall_s: float
    """Wall time of the batches run now, from the cluster being up to the last part [s]."""
    runs_per_minute: float
    """(Scene, method) runs finished per minute of wall time."""
    scheduler: str
    """``embedded`` or the address used."""


def _connect(scheduler: str | None, workers: int | None, timeout: float) -> tuple[Any, Any]:
    """A client, and the embedded cluster it owns (``None`` for an external scheduler).

    Raises:
        InvalidParameter: a scheduler address that is not ``tcp://HOST:PORT``.
        ConnectionError: the scheduler cannot be reached within ``timeout`` [s].
    """
    from distributed import Client, LocalCluster

    if scheduler is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.ERROR,
        )
        return Client(cluster), cluster
    if not scheduler.startswith("tcp://") or ":" not in scheduler[len("tcp://") :]:
        raise InvalidParameter(f"scheduler must be tcp://HOST:PORT, got {scheduler!r}")
    try:
        return Client(scheduler, timeout=timeout), None
    except (OSError, TimeoutError) as exc:
        raise ConnectionError(f"cannot reach the Dask scheduler at {scheduler} within {timeout:g} s ({exc})") from None


def run_study(
    config: StudyConfig,
    methods: tuple[StudyMethod, ...],
    folder: Path,
    scheduler: str | None = None,
    workers: int | None = None,
    timeout: float = 10.0,
    progress: bool = True,
    fresh: bool = False,
    on_part: Callable[[str], None] | None = None,
) -> EngineReport:
    """Run every batch of ``config`` not yet in ``folder``; each batch's rows become a Parquet part.

    Args:
        config: The study.
        methods: The study methods named by ``config.methods``.
        folder: The study folder (created).
        scheduler: ``tcp://HOST:PORT`` of an existing cluster; ``None``: an embedded one.
        workers: Worker processes of the embedded cluster (default: one per core).
        timeout: Time allowed to reach an external scheduler [s].
        progress: Show a progress bar (tqdm, on stderr).
        fresh: Discard the parts already in ``folder``.
        on_part: Called with each batch key once its part is written.

    Raises:
        InvalidParameter: the folder holds a study with other parameters, a bad address.
        ConnectionError: the scheduler cannot be reached.
    """
    store.write_config(folder, config.as_json(), fresh)
    finished = store.done(folder)
    todo = [b for b in config.batches() if b[0] not in finished]
    total = len(config.batches())
    n_runs = 0
    if not todo:
        return EngineReport(0, 0, total, 0.0, 0.0, scheduler or "embedded")
    from distributed import as_completed

    client, cluster = _connect(scheduler, workers, timeout)
    token = uuid.uuid4().hex[:8]
    t0 = time.perf_counter()
    try:
        n_workers = max(len(client.scheduler_info().get("workers", {})), 1)
        futures = {
            client.submit(
                run_scenes,
                config.seed,
                family,
                indices,
                tuple(m for m in methods if m.label in config.methods_of(family)),
                config.duration,
                config.dt,
                key=f"study-{key}-{token}",
                retries=RETRIES,
                pure=False,
            ): key
            for key, family, indices in todo
        }
        bar = tqdm(
            total=total, initial=total - len(todo), desc="study", unit="batch", disable=not progress, file=sys.stderr
        )
        try:
            for fut in as_completed(futures):
                key = futures[fut]
                rows = fut.result()
                store.write_part(folder, key, rows)
                n_runs += len(rows)
                fut.release()
                bar.update(1)
                if on_part is not None:
                    on_part(key)
        finally:
            bar.close()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    wall = time.perf_counter() - t0
    return EngineReport(
        n_workers, len(todo), total, wall, 60.0 * n_runs / wall if wall > 0 else 0.0, scheduler or "embedded"
    )
