"""Light on the wire: the plots' window, min-max decimation, float32, and bytes per client."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
from numpy.testing import assert_allclose, assert_array_equal
from websockets.sync.client import connect

from app.core.settings import ServeOptions, Settings
from app.core.simcore import History, history_columns
from app.wire import BUDGET_BYTES_S, PLOT_COLUMNS, PLOT_HZ, PLOT_WINDOW_S, decimate_minmax, plot_bytes


def test_decimation_keeps_each_columns_extremes() -> None:
    rng = np.random.default_rng(7)
    n, columns = 2003, 40
    t = np.cumsum(rng.uniform(0.5, 1.5, n))
    ys = rng.normal(size=(3, n))
    ys[1, 500:560] = np.nan  # a gap inside one column's run and across two
    ys[2, :] = np.nan
    td, yd = decimate_minmax(t, ys, columns)
    assert td.dtype == np.float32 and yd.dtype == np.float32
    assert td.shape == (2 * columns,) and yd.shape == (3, 2 * columns)
    # Independent reference: the runs by integer division, extremes by a loop.
    edges = [k * n // columns for k in range(columns + 1)]
    for k in range(columns):
        a, b = edges[k], edges[k + 1]
        assert td[2 * k] == np.float32(t[a]) and td[2 * k + 1] == np.float32(t[b - 1])
        for s in range(2):
            run = ys[s, a:b]
            finite = run[np.isfinite(run)]
            lo, hi = (finite.min(), finite.max()) if finite.size else (np.nan, np.nan)
            assert_allclose(yd[s, 2 * k : 2 * k + 2], np.array([lo, hi], np.float32), rtol=0, atol=0)
    assert np.isnan(yd[2]).all()
    # The global extremes of the full-rate line survive.
    assert yd[0].max() == np.float32(ys[0].max()) and yd[0].min() == np.float32(ys[0].min())


def test_short_series_are_sent_as_they_are() -> None:
    t = np.arange(10.0)
    ys = np.vstack([t**2, -t])
    td, yd = decimate_minmax(t, ys, 5)
    assert_array_equal(td, t.astype(np.float32))
    assert_array_equal(yd, ys.astype(np.float32))
    with pytest.raises(ValueError, match="columns"):
        decimate_minmax(t, ys, 0)


def test_plots_send_the_last_window_decimated_with_a_dip_kept(robot: Any) -> None:
    from app.gui import Plots

    cols = history_columns(robot.segment_roles, robot.nv)
    hist = History(cols, capacity=4000)
    n = 3000  # 30 s at 100 Hz
    c = hist.index
    dip_at = n - 700  # 7 s before the end: inside the window, one sample only
    for k in range(n):
        row = np.full(len(cols), np.nan)
        row[c["t_s"]] = 0.01 * k
        row[c["error_m"]] = 1e-3 * (1 + np.sin(0.01 * k))
        for r in robot.segment_roles:
            row[c[f"clearance_{r}_m"]] = 0.2
        if k == dip_at:
            row[c[f"clearance_{robot.segment_roles[1]}_m"]] = 0.004
        for j in range(robot.nv):
            row[c[f"tau_{j + 1}_Nm"]] = 1.0
        hist.append(row)
    server = viser.ViserServer(port=0, verbose=False)
    try:
        plots = Plots(server)
        plots.update(hist, ghost=False)
        t = plots.distance.data[0]
        assert t.dtype == np.float32 and len(t) == 2 * PLOT_COLUMNS
        assert_allclose(t[-1], 0.01 * (n - 1), rtol=1e-6)
        assert_allclose(t[0], 0.01 * (n - PLOT_WINDOW_S * 100), rtol=1e-6)
        clearances = np.array(plots.distance.data[1 : 1 + len(robot.segment_roles)])
        assert_allclose(np.nanmin(clearances), 4.0, rtol=1e-6)  # mm: the one-sample dip is drawn
        err = plots.error.data[1]
        window = 1e-3 * (1 + np.sin(0.01 * np.arange(n - 2000, n))) * 1000
        assert_allclose([err.min(), err.max()], [window.min(), window.max()], rtol=1e-6)
        sent = sum(a.nbytes for h in (plots.distance, plots.error, plots.e_n, plots.torque) for a in h.data)
        n_arrays = sum(len(h.data) for h in (plots.distance, plots.error, plots.e_n, plots.torque))
        assert sent == plot_bytes(n_arrays)
        assert sent * PLOT_HZ < 0.6 * BUDGET_BYTES_S  # the plots' share leaves room for poses and status
    finally:
        server.stop()


CAMERA_FIELDS = {
    "type": "ViewerCameraMessage",
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (1.0, -1.0, 1.0),
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": (0.0, 0.0, 0.5),
    "up_direction": (0.0, 0.0, 1.0),
}


def test_a_client_receives_under_the_budget_at_steady_state(robot: Any, tmp_path: Path) -> None:
    import msgspec

    from app.server import App

    app = App(ServeOptions(port=0, export_dir=str(tmp_path), settings=Settings(task="loop")), robot).start()
    counts = {"bytes": 0, "frames": 0}
    lock = threading.Lock()
    counting = threading.Event()
    try:
        ws = connect(f"ws://127.0.0.1:{app.port}", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10)  # type: ignore[list-item]
        ws.recv(timeout=10)
        ws.send(msgspec.msgpack.encode(CAMERA_FIELDS))

        def read() -> None:
            try:
                while True:
                    msg = ws.recv()
                    if counting.is_set():
                        with lock:
                            counts["bytes"] += len(msg)
                            counts["frames"] += 1
            except Exception:
                return

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        time.sleep(2.0)  # the scene's replay and the first plots are not steady state
        f0 = app.session.frames_sent
        counting.set()
        t0 = time.perf_counter()
        time.sleep(3.0)  # three plot updates and ~90 pose frames
        wall = time.perf_counter() - t0
        with lock:
            rate = counts["bytes"] / wall
        poses = (app.session.frames_sent - f0) / wall
        ws.close()
        reader.join(5)
    finally:
        assert app.close(timeout=3.0)  # (the 1 s bound is tests/test_server.py's)
    assert rate < BUDGET_BYTES_S, f"{rate:.0f} B/s per client"
    assert rate > 0.3 * plot_bytes(26) * PLOT_HZ  # the plots did arrive (26 arrays in the page's four charts)
    assert poses >= 27.0, f"{poses:.1f} pose frames/s"


@pytest.mark.parametrize("tool", ["flange", "spoon"])
def test_joint_poses_match_the_urdf_forward_kinematics(tool: str) -> None:
    """The closed-form joint rotations equal yourdfpy's parent-to-child transforms."""
    import yourdfpy
    from viser import transforms as tf
    from viser.extras import ViserUrdf

    from app.scene import JointPoses
    from robot import model as robot_model

    rob = robot_model.load(geometry="fitted", tool=tool)
    urdf = yourdfpy.URDF.load(str(rob.urdf_path), mesh_dir=str(Path(rob.urdf_path).parent))
    server = viser.ViserServer(port=0, verbose=False)
    try:
        view = ViserUrdf(server, urdf, root_node_name="/arm")
        poses = JointPoses(view)
        assert poses.supported and len(poses.moving) == rob.nv
        rng = np.random.default_rng(3)
        for _ in range(5):
            q = rng.uniform(-2.5, 2.5, rob.nv)
            poses.update(q)
            urdf.update_cfg(q)
            for joint, frame in zip(view._joint_map_values, view._joint_frames, strict=True):
                T = urdf.get_transform(joint.child, joint.parent)
                R_sent = tf.SO3(np.asarray(frame.wxyz)).as_matrix()
                assert_allclose(R_sent, T[:3, :3], atol=1e-9)
                assert_allclose(frame.position, T[:3, 3], atol=1e-12)  # fixed by the origin
    finally:
        server.stop()
