"""The study's folder: runs streamed to Parquet one batch at a time, merged into one sorted table.

Layout of a study folder::

    study.json          the study's parameters (a resumed study must have the same)
    parts/<batch>.parquet   one file per finished batch, written whole then renamed into place
    runs.parquet        every run, sorted by (family, index, method), written at the end
    summary.json, *.png the statistics and figures (:mod:`app.study.report`, :mod:`app.study.figures`)

A batch's part appears only once its file is complete (written to a temporary name, then
``os.replace``), so a study interrupted at any point resumes by running the batches without a
part; a half-written temporary file is ignored and overwritten.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from robot.errors import InvalidParameter

SCHEMA = pa.schema(
    [
        ("family", pa.string()),
        ("index", pa.int64()),
        ("method", pa.string()),
        ("on_path", pa.bool_()),
        ("n_obstacles", pa.int64()),
        ("start_clearance_mm", pa.float64()),
        ("success", pa.bool_()),
        ("clear", pa.bool_()),
        ("tracked", pa.bool_()),
        ("collision", pa.bool_()),
        ("self_collision", pa.bool_()),
        ("min_clearance_mm", pa.float64()),
        ("time_below_safe_s", pa.float64()),
        ("max_tracking_error_mm", pa.float64()),
        ("rms_tracking_error_mm", pa.float64()),
        ("max_orientation_error_deg", pa.float64()),
        ("joint_limit_steps", pa.int64()),
        ("max_limit_excursion_deg", pa.float64()),
        ("max_joint_speed_ratio", pa.float64()),
        ("max_torque_ratio", pa.float64()),
        ("max_torque_step_Nm", pa.float64()),
        ("task_scaled_steps", pa.int64()),
        ("diverged", pa.bool_()),
        ("t_end_s", pa.float64()),
        ("wall_s", pa.float64()),
    ]
)
"""The runs table: one row per (scene, method). ``wall_s`` (the run's wall time [s]) is the
only column that differs between two runs of the same study."""
SORT_KEYS = [("family", "ascending"), ("index", "ascending"), ("method", "ascending")]
"""The table's order, whatever order the batches finished in."""
CONFIG_FILE, PARTS, RUNS_FILE = "study.json", "parts", "runs.parquet"


def batch_key(family: str, start: int) -> str:
    """File stem of the batch of ``family`` starting at scene ``start``."""
    return f"{family}-{start:07d}"


def write_config(folder: Path, config: dict[str, Any], fresh: bool) -> None:
    """Record the study's parameters, or check them against those already there.

    Raises:
        InvalidParameter: the folder holds parts of a study with other parameters (and not ``fresh``).
    """
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / CONFIG_FILE
    if fresh:
        for part in (folder / PARTS).glob("*.parquet"):
            part.unlink()
    elif path.exists() and any((folder / PARTS).glob("*.parquet")):
        old = json.loads(path.read_text())
        if old != config:
            changed = sorted(k for k in set(old) | set(config) if old.get(k) != config.get(k))
            raise InvalidParameter(
                f"out: {folder} holds a study with other parameters ({', '.join(changed)}); "
                "use --fresh to start over or another --out"
            )
    path.write_text(json.dumps(config, indent=1) + "\n")


def done(folder: Path) -> set[str]:
    """Keys of the batches whose part is complete."""
    return {p.stem for p in (folder / PARTS).glob("*.parquet")}


def write_part(folder: Path, key: str, rows: Sequence[dict[str, Any]]) -> Path:
    """Write one finished batch's rows as ``parts/<key>.parquet`` (atomically)."""
    parts = folder / PARTS
    parts.mkdir(parents=True, exist_ok=True)
    final, tmp = parts / f"{key}.parquet", parts / f".{key}.parquet.tmp"
    pq.write_table(pa.Table.from_pylist(list(rows), schema=SCHEMA), tmp)
    os.replace(tmp, final)
    return final


def merged(folder: Path) -> pa.Table:
    """Every part's rows in one table, sorted by :data:`SORT_KEYS`."""
    paths = sorted((folder / PARTS).glob("*.parquet"))
    if not paths:
        return SCHEMA.empty_table()
    return pa.concat_tables([pq.read_table(p, schema=SCHEMA) for p in paths]).sort_by(SORT_KEYS)


def write_runs(folder: Path, table: pa.Table) -> Path:
    """``runs.parquet`` (zstd-compressed)."""
    path = folder / RUNS_FILE
    pq.write_table(table, path, compression="zstd")
    return path


def read_runs(path: Path) -> pa.Table:
    """A runs table written by :func:`write_runs`."""
    return pq.read_table(path, schema=SCHEMA)
