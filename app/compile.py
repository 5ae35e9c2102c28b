"""``lwa4-avoid compile``: compile the step's kernels ahead of time into the user cache folder.

The kernels of :mod:`robot.kernels` are compiled by numba at their first call and cached on
disk (``robot.kernels.cache_dir()``: ``$LWA4_AVOID_CACHE_DIR``, else the per-user cache).
This command makes every call the library makes once -- a step of the full arm and of the
reduced section 6.1 model, both compensations, and the helpers used outside the loop -- so a
later process (a fresh container, say) loads them from the cache instead of compiling.
"""

from __future__ import annotations

import argparse
import json
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="print only the JSON summary")


def compile_all() -> dict[str, object]:
    """Make every compiled call once; returns the cache folder and the time it took [s]."""
    import numpy as np

    from robot import controller as ctl
    from robot import kernels as K
    from robot import model as robot_model
    from robot.objectives import METHODS, make_objective
    from robot.sim import Obstacles, SimParams, Simulation
    from robot.trajectory import Hold, Line, MovableTarget

    t0 = time.perf_counter()
    obstacles = Obstacles.of([[0.0, -0.06, 0.6], [0.3, 0.2, 0.5]], [0.0, 0.05])
    for rob, axes in ((robot_model.load(), (0, 1, 2)), (robot_model.planar_model(), (0, 2))):
        for compensation in ("gravity", "full"):
            params = SimParams(controller=ctl.ControllerParams(task_axes=axes, compensation=compensation))
            sim = Simulation(rob, params, obstacles, record_capacity=4)
            start = tuple(sim.trajectory.sample(0.0)[0])
            for traj in (Hold(start), Line(start), MovableTarget(start)):  # type: ignore[arg-type]
                sim.trajectory = traj
                sim.step()
            sim.snapshot()
    qp = Simulation(robot_model.load(), SimParams(objective=make_objective("cbf-qp")), obstacles, record_capacity=4)
    for _ in range(2):  # the barrier QP's assembly and command (its rows with a pair in range)
        qp.step()
    for name in METHODS:
        make_objective(name).escape_speed(np.array([0.1]))
    K.self_pairs(np.zeros((2, 6)), np.zeros((2, K.G_N)), np.array([[0.0, 1.0]]), np.zeros((1, K.SELF_N)))
    return {"cache_dir": str(K.cache_dir()), "seconds": round(time.perf_counter() - t0, 2)}


def main(args: argparse.Namespace) -> int:
    info = compile_all()
    if not args.quiet:
        print(f"compiled kernels cached in {info['cache_dir']} ({info['seconds']} s)")
    print(json.dumps(info))
    return 0
