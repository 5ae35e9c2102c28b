"""What the page is sent, and how much: the live plots' window, decimation and rate.

viser's uPlot charts cannot append: every update resends each series whole. So the plots keep
a readable window (:data:`PLOT_WINDOW_S`), are decimated to what a chart's width can show
(:data:`PLOT_COLUMNS` pixel columns, each drawn from the smallest and the largest sample that
falls in it, so that a short dip in a clearance stays visible), are sent in float32 and at
:data:`PLOT_HZ`. With the page's four charts (26 arrays, the x axes included) that is about
25 kB a second per client. The poses go at 30 frames/s (a few hundred bytes each), the
closest-point segments and escape arrows at :data:`PAIR_HZ`, the status text at 5 Hz: the
page stays under :data:`BUDGET_BYTES_S` per client (measured by ``app/server_bench.py``; see
docs/PERFORMANCE.md). The full-rate history stays on the server for the CSV export.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]

PLOT_WINDOW_S = 20.0
"""Time shown by the live plots [s]."""
PLOT_COLUMNS = 120
"""Pixel columns a chart is decimated to (about its width in the panel); two points each."""
PLOT_HZ = 1.0
"""Plot updates per second [Hz] (each one resends every series whole)."""
PAIR_HZ = 15.0
"""Updates per second of the closest-point segments and escape arrows [Hz] (poses: 30 Hz)."""
BUDGET_BYTES_S = 60_000
"""Websocket bytes per second per client the page must stay under at steady state [B/s]."""


def decimate_minmax(t: FloatArray, ys: FloatArray, columns: int) -> tuple[Float32Array, Float32Array]:
    """Min-max decimation of time series to ``columns`` pixel columns, in float32.

    The samples are cut into ``columns`` runs of (nearly) equal count; each run becomes two
    points, at its first and its last time, carrying the smallest and the largest value of
    each series in the run (NaN where a series has only NaN there). A line through them
    covers, in every column, exactly the span of values the full-rate line would: extremes
    are kept, not averaged away. Fewer samples than ``2 * columns`` are returned as they are.

    Args:
        t: Sample times ``(n,)`` [s], increasing.
        ys: Series ``(k, n)`` (any unit).
        columns: Pixel columns (>= 1).

    Returns:
        Times ``(m,)`` and series ``(k, m)``, float32, ``m = min(n, 2 * columns)``.
    """
    t = np.asarray(t, dtype=np.float64)
    ys = np.atleast_2d(np.asarray(ys, dtype=np.float64))
    n = t.shape[0]
    if ys.shape[1] != n:
        raise ValueError(f"series have {ys.shape[1]} samples, times {n}")
    if columns < 1:
        raise ValueError(f"columns must be >= 1, got {columns}")
    if n <= 2 * columns:
        return t.astype(np.float32), ys.astype(np.float32)
    edges = np.linspace(0, n, columns + 1).astype(np.int64)
    starts, ends = edges[:-1], edges[1:] - 1
    t_out = np.empty(2 * columns)
    t_out[0::2], t_out[1::2] = t[starts], t[ends]
    # NaN-aware reductions per run; an all-NaN run gives NaN (a gap), not a warning.
    lo = np.fmin.reduceat(ys, starts, axis=1)
    hi = np.fmax.reduceat(ys, starts, axis=1)
    y_out = np.empty((ys.shape[0], 2 * columns))
    y_out[:, 0::2], y_out[:, 1::2] = lo, hi
    return t_out.astype(np.float32), y_out.astype(np.float32)


def plot_bytes(n_series: int, columns: int = PLOT_COLUMNS) -> int:
    """Payload of one update of charts with ``n_series`` series, x included [bytes] (float32)."""
    return 4 * 2 * columns * n_series


def send_plot(handle: Any, data: tuple[Float32Array, ...]) -> None:
    """Set a uPlot chart's data and send it in float32.

    viser 1.1 casts an assigned ``GuiUplotHandle.data`` to float64 (its declared prop type)
    before sending, doubling the bytes; its update message itself carries any dtype, and the
    client turns a ``<f4`` buffer into a ``Float32Array``, which uPlot reads like any array.
    So the handle's state is set to the float32 arrays and one update is queued with them
    (a client that connects later gets that update from viser's message buffer).

    Args:
        handle: A ``viser.GuiUplotHandle``.
        data: The x values then each series, all float32 and of one length.
    """
    if any(a.dtype != np.float32 for a in data):
        raise ValueError("send_plot sends float32 arrays only")
    impl = handle._impl
    if impl.removed:
        return
    impl.props.data = data
    handle._queue_update("data", data)
