"""The control-barrier QP on the conflict scene (a sphere crossing the tip's own path) beside the
escape velocity, and the QP's fields in a run's summary."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from app.experiments.args import add_arguments
from app.experiments.barrier import CONFLICT_T_CROSS, scene_specs
from app.experiments.cli import options_of
from app.experiments.runner import simulate
from robot.objectives import BarrierQp


@pytest.fixture(scope="module")
def conflict() -> dict[str, object]:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    opts = options_of(parser.parse_args(["barrier-qp", "--reading", "arm", "--jobs", "1"]))
    ev, qp = scene_specs(opts)["conflict"]
    return {"escape-velocity": simulate(ev), "cbf-qp": simulate(qp)}


def test_the_qp_keeps_clearance_where_the_task_would_break_it_and_tracks_again_after(conflict: dict) -> None:
    qp, ev = conflict["cbf-qp"], conflict["escape-velocity"]
    d_safe_mm = BarrierQp().d_safe * 1000.0

    def clearance(r: object) -> np.ndarray:
        d = r.series["distance_mm"]  # type: ignore[attr-defined]
        return d.reshape(len(d), -1).min(axis=1)

    t, err = qp.series["t"], qp.series["error_mm"]
    s = qp.summary
    # safety wins: the clearance stays at d_safe on every solved step, the task error grows ...
    assert s["qp_failed_steps"] == 0
    assert s["qp_max_shortfall_mm"] <= 1.0
    assert clearance(qp).min() >= d_safe_mm - 1.0
    assert err[(t > CONFLICT_T_CROSS - 1.0) & (t < CONFLICT_T_CROSS + 2.0)].max() > 20.0
    # ... and recovers once the sphere has passed
    assert err[t > t[-1] - 1.0].max() < 2.0
    assert s["joint_limit_steps"] == 0 and s["max_joint_speed_ratio"] <= 1.0 and s["max_torque_ratio"] <= 1.0
    # the paper's law keeps tracking and lets the sphere through the tool
    assert ev.series["error_mm"].max() < 5.0
    assert clearance(ev).min() < 0.0 and ev.summary["collision"]
