"""The study on Dask: the same table in-process, on an embedded cluster, on a scheduler and a worker
started as separate processes; a resumed study equal to an uninterrupted one; a killed worker's
batch rerun; an unreachable scheduler refused within its timeout.

Tiny studies (0.3 s of simulated time, two methods, two scenes per family) keep it short.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pyarrow as pa
import pytest

from app.study import methods, store
from app.study.engine import StudyConfig, run_study
from app.study.metrics import run_scenes

CONFIG = StudyConfig(
    seed=3,
    scenes=2,
    families=("spheres", "planar", "feeding"),
    methods=("ev-lambda-1", "reciprocal"),
    duration=0.3,
    dt=1e-3,
    batch_size=1,
)
METHODS = methods.select(CONFIG.methods)


def _rows(table: pa.Table) -> list[dict]:
    """Rows without the wall time, NaN made comparable."""
    out = []
    for row in table.drop(["wall_s"]).to_pylist():
        out.append({k: ("nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()})
    return out


@pytest.fixture(scope="module")
def reference() -> list[dict]:
    """The study computed in this process, batch by batch, sorted: what every engine must give."""
    rows = []
    for _, family, indices in CONFIG.batches():
        rows += run_scenes(CONFIG.seed, family, indices, METHODS, CONFIG.duration, CONFIG.dt)
    return _rows(pa.Table.from_pylist(rows, schema=store.SCHEMA).sort_by(store.SORT_KEYS))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def loopback() -> Iterator[str]:
    """``dask scheduler`` and ``dask worker`` as two separate processes on 127.0.0.1."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    env = {**os.environ, "DASK_DISTRIBUTED__LOGGING__DISTRIBUTED": "error"}
    scheduler = subprocess.Popen(
        [*dask, "--host", "127.0.0.1", "--port", str(port), "--dashboard-address", ":0", "--no-dashboard"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    worker = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "2", "--nthreads", "1"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    from distributed import Client

    try:
        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for p in (worker, scheduler):
            p.terminate()
        for p in (worker, scheduler):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_embedded_cluster_gives_the_reference_table(reference: list[dict], tmp_path: Path) -> None:
    report = run_study(CONFIG, METHODS, tmp_path, workers=1, progress=False)
    assert report.workers == 1 and report.batches_run == len(CONFIG.batches())
    assert _rows(store.merged(tmp_path)) == reference


def test_separate_scheduler_and_worker_give_the_same_table(
    reference: list[dict], loopback: str, tmp_path: Path
) -> None:
    report = run_study(CONFIG, METHODS, tmp_path, scheduler=loopback, progress=False)
    assert report.workers == 2 and report.scheduler == loopback
    assert _rows(store.merged(tmp_path)) == reference


class _Interrupt(Exception):
    pass


def test_resumed_study_equals_an_uninterrupted_one(reference: list[dict], loopback: str, tmp_path: Path) -> None:
    written: list[str] = []

    def stop_after_two(key: str) -> None:
        written.append(key)
        if len(written) == 2:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        run_study(CONFIG, METHODS, tmp_path, scheduler=loopback, progress=False, on_part=stop_after_two)
    assert store.done(tmp_path) == set(written)
    report = run_study(CONFIG, METHODS, tmp_path, scheduler=loopback, progress=False)
    assert report.batches_run == len(CONFIG.batches()) - 2  # the finished two are not redone
    assert _rows(store.merged(tmp_path)) == reference
    with pytest.raises(Exception, match="other parameters"):  # another study into the same folder
        run_study(StudyConfig(**{**CONFIG.__dict__, "seed": 4}), METHODS, tmp_path, scheduler=loopback, progress=False)


def test_killed_worker_loses_nothing(tmp_path: Path) -> None:
    """A worker process killed while it runs a batch: the batch is rerun elsewhere, the table is whole."""
    from distributed import Client, LocalCluster

    config = StudyConfig(**{**CONFIG.__dict__, "families": ("feeding",), "scenes": 4, "batch_size": 2, "duration": 2.0})
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster,
        Client(cluster) as client,
    ):
        done = threading.Event()
        result: list[object] = []

        def study() -> None:
            try:
                result.append(run_study(config, METHODS, tmp_path, scheduler=cluster.scheduler_address, progress=False))
            finally:
                done.set()

        thread = threading.Thread(target=study)
        thread.start()
        pids = client.run(os.getpid)
        killed = None
        deadline = time.monotonic() + 120
        while killed is None and time.monotonic() < deadline and not done.is_set():
            busy = [w for w, tasks in client.processing().items() if tasks]
            if busy and not store.done(tmp_path):
                time.sleep(0.2)  # inside the batch (two scenes, two methods, 2 s each)
                busy = [w for w, tasks in client.processing().items() if tasks]
                if busy:
                    killed = busy[0]
                    os.kill(pids[killed], signal.SIGKILL)
            time.sleep(0.05)
        thread.join(timeout=180)
    assert killed is not None, "no worker was busy to be killed"
    assert result, "the study did not finish"
    table = store.merged(tmp_path)
    assert table.num_rows == config.scenes * len(METHODS)
    rows = []
    for _, family, indices in config.batches():
        rows += run_scenes(config.seed, family, indices, METHODS, config.duration, config.dt)
    assert _rows(table) == _rows(pa.Table.from_pylist(rows, schema=store.SCHEMA).sort_by(store.SORT_KEYS))


def test_unreachable_scheduler_is_refused_within_the_timeout(tmp_path: Path) -> None:
    address = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match="cannot reach the Dask scheduler"):
        run_study(CONFIG, METHODS, tmp_path, scheduler=address, timeout=2.0, progress=False)
    assert time.monotonic() - t0 < 10.0
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "study",
            "--quick",
            "--scheduler",
            address,
            "--timeout",
            "1",
            "--out",
            str(tmp_path / "q"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 1 and "cannot reach the Dask scheduler" in out.stderr


def test_quick_study_writes_its_folder(tmp_path: Path) -> None:
    """``lwa4-avoid study --quick``: every method, the table, the summary, the tables and the three figures.

    The barrier QP is left out of the feeding family (``--skip``): its step there costs tens of
    milliseconds (22 spheres, about 50 rows in range), minutes for the three scenes.
    """
    argv = ["study", "--quick", "--no-progress", "--out", str(tmp_path), "--skip", "cbf-qp:feeding"]
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", *argv],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    import json

    summary = json.loads((tmp_path / "summary.json").read_text())
    table = store.read_runs(tmp_path / store.RUNS_FILE)
    labels = methods.labels()
    assert table.num_rows == 3 * (3 * len(labels) - ("cbf-qp" in labels))
    assert set(table.column("method").to_pylist()) == set(labels)
    for f in ("success.png", "clearance_cdf.png", "paired_clearance.png", "tables.md"):
        assert (tmp_path / f).stat().st_size > 0
    ok = sum(table.column("success").to_pylist())
    per = summary["per_method"]
    assert sum(per["all"][m]["success"]["k"] + per["on_path"][m]["success"]["k"] for m in labels) == ok
