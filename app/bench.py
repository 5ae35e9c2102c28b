"""``lwa4-avoid bench``: time one control step against the Pinocchio calls it makes.

For 1, 10 and 100 sphere obstacles (seeded, in the arm's workspace, clear of the arm at q0)
and for each objective function, the benchmark times ``Simulation.step()`` -- everything the
server's loop does per arm and step: controller, plant, checks and the recorder row -- on
the paper's straight-line task run back and forth. Interleaved with every timed step, at the
same state, it times the *floor*: exactly the C++ calls the step makes, back to back and
nothing else (:data:`FLOOR_CALLS`: ``crba``, ``computeGeneralizedGravity``,
``computeJointJacobiansTimeVariation``, ``aba``). Beside it, as a reference and not as part
of the floor, it times coal's ``computeDistances`` over the same primitive-obstacle pairs
(what the step's compiled distance stage replaces).

Figures: median and 90th percentile of the step [us], median of the floor [us], their ratio,
median of the coal reference [us] and the real-time factor at 1 kHz (``1 ms / median step``;
for two arms, the compare mode of the server, both arms' steps together). It also times
``Simulation.run`` of the paper's section 6.2 run (the core of ``lwa4-avoid run benchmark``)
and, with ``--cold-start``, the first step of a fresh process with an empty and with a warm
compilation cache. ``NUMBA_DISABLE_JIT=1 lwa4-avoid bench`` times the same step as plain Python.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from robot import model as robot_model
from robot.controller import ControllerParams
from robot.distances import CoalDistances, distances_at
from robot.errors import InvalidParameter, SimulationDiverged
from robot.matching import equal_escape_speed_gain
from robot.objectives import METHODS, BarrierQp, EscapeVelocity, Objective, ReciprocalDistance, make_objective
from robot.sim import Obstacles, SimParams, Simulation
from robot.trajectory import Line

FloatArray = npt.NDArray[np.float64]

WORKSPACE_LO = (-0.7, -0.7, 0.0)
"""Lower corner of the box obstacles are drawn in [m]."""
WORKSPACE_HI = (0.7, 0.7, 1.2)
"""Upper corner of the box obstacles are drawn in [m]."""
MAX_RADIUS = 0.05
"""Obstacle radii are drawn in [0, MAX_RADIUS] [m]."""
START_CLEARANCE = 0.1
"""Smallest distance of a drawn obstacle to every link at q0 [m]."""
MATCH_DISTANCE = 0.1
"""Distance at which the baselines ask for the escape velocity's speed [m] (as the server)."""
ESCAPE_LENGTH_SCALE = 0.1
"""Decay length of the escape velocity in the benchmark scenes [m]."""
BLOCK = 100
"""Steps timed back to back before as many kernel floors are."""


@dataclass(frozen=True)
class Case:
    """One benchmark case: obstacle count, objective(s) and number of arms."""

    obstacles: int
    objective: str
    arms: int


MAX_STEPS = 1_000_000
"""Upper bound on timed (and warm-up) steps per case: about a minute per case as plain Python."""


def bench_obstacles(robot: robot_model.RobotModel, n: int, seed: int) -> Obstacles:
    """``n`` seeded spheres in the workspace box, each at least START_CLEARANCE from the arm at q0."""
    rng = np.random.default_rng(seed)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot_model.q0_of(robot))
    centres: list[FloatArray] = []
    radii: list[float] = []
    while len(centres) < n:
        c = rng.uniform(WORKSPACE_LO, WORKSPACE_HI, (64, 3))
        r = rng.uniform(0.0, MAX_RADIUS, 64)
        d = distances_at(robot, data, np.column_stack([c, r])).d.min(axis=0)
        for k in np.nonzero(d >= START_CLEARANCE)[0][: n - len(centres)]:
            centres.append(c[k])
            radii.append(float(r[k]))
    return Obstacles.of(np.array(centres).reshape(-1, 3), radii)


def bench_objective(name: str, n_obstacles: int) -> Objective:
    """The objective ``name`` with gains that keep the loop stable with ``n_obstacles``.

    The escape velocity uses ``v_m = 20 m/s`` (paper, 6.2) and a 0.1 m decay length; the
    baselines get their gain by the server's rule, equal escape speed at d_ref = MATCH_DISTANCE
    (:func:`robot.matching.equal_escape_speed_gain`). Beyond 10 obstacles every gain is scaled
    by ``10 / n`` so that the summed demand stays bounded. The gains change no timing: every
    pair costs the same.
    """
    f = min(1.0, 10.0 / max(n_obstacles, 1))
    ev = EscapeVelocity(v_m=20.0 * f, length_scale=ESCAPE_LENGTH_SCALE)
    if name == EscapeVelocity.name:
        return ev
    if name == BarrierQp.name:  # the QP's parameters from the table
        return BarrierQp()
    if name not in METHODS:
        raise InvalidParameter(f"objective must be one of {sorted(METHODS)}, got {name!r}")
    return make_objective(name, gain=equal_escape_speed_gain(name, ev, MATCH_DISTANCE))


def _line_sim(
    robot: robot_model.RobotModel, objective: Objective, obstacles: Obstacles, limits: str = "off"
) -> Simulation:
    params = SimParams(controller=ControllerParams(limits=limits), objective=objective)  # type: ignore[arg-type]
    sim = Simulation(robot, params, obstacles, record_capacity=20000)
    sim.trajectory = Line(tuple(sim.trajectory.point), loop=True)  # type: ignore[attr-defined]
    return sim


FLOOR_CALLS = ("crba", "computeGeneralizedGravity", "computeJointJacobiansTimeVariation", "aba")
"""The C++ calls ``Simulation.step`` makes, in its order (gravity-only compensation)."""


class KernelFloor:
    """The step's own C++ calls, back to back, on a private ``pin.Data``: nothing else.

    Reads the simulation's state in place (views of its q, v and last torque taken once), so
    the timed call holds no Python work beyond the four calls.
    """

    def __init__(self, sim: Simulation) -> None:
        self.model = sim.model
        self.data = sim.model.createData()
        self.q, self.v, self.tau = sim.q, sim.v, sim.state.outputs[0].tau

    def __call__(self) -> None:
        m, d, q, v, tau = self.model, self.data, self.q, self.v, self.tau
        pin.crba(m, d, q)
        pin.computeGeneralizedGravity(m, d, q)
        pin.computeJointJacobiansTimeVariation(m, d, q, v)
        pin.aba(m, d, q, v, tau)


class CoalReference:
    """coal's ``computeDistances`` over the step's primitive-obstacle pairs (a reference, not the floor)."""

    def __init__(self, sim: Simulation, obstacles: Obstacles) -> None:
        self.model = sim.model
        self.data = sim.model.createData()
        self.coal = CoalDistances(sim.robot, obstacles.centres, obstacles.radii)
        self.q = sim.q

    def __call__(self) -> None:
        pin.computeDistances(self.model, self.data, self.coal.geom_model, self.coal.geom_data, self.q)


def _interleaved_timings(
    step: Callable[[], None], floor: Callable[[], None], coal: Callable[[], None], steps: int, warmup: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Warm all three up, then time ``steps`` calls of each [ns].

    Blocks of steps alternate with blocks of floors and of the coal reference: all see the same
    machine load, and each runs with its own working set in cache, as it would in a loop of
    its own.
    """
    for _ in range(warmup):
        step()
        floor()
        coal()
    out = [np.empty(steps), np.empty(steps), np.empty(steps)]
    clock = time.perf_counter_ns
    for start in range(0, steps, BLOCK):
        block = range(start, min(start + BLOCK, steps))
        for fn, ns in zip((step, floor, coal), out, strict=True):
            for i in block:
                t0 = clock()
                fn()
                ns[i] = clock() - t0
    return out[0], out[1], out[2]


def _figures(step_ns: FloatArray, floor_ns: FloatArray, coal_ns: FloatArray, dt: float) -> dict[str, float]:
    """Median and p90 step, median floor [us], their ratio, the coal reference [us] and the
    real-time factor at ``dt``."""
    step_med = float(np.median(step_ns)) / 1000.0
    floor_med = float(np.median(floor_ns)) / 1000.0
    return {
        "step_us_median": round(step_med, 2),
        "step_us_p90": round(float(np.percentile(step_ns, 90)) / 1000.0, 2),
        "floor_us_median": round(floor_med, 2),
        "ratio": round(step_med / floor_med, 2),
        "coal_distances_us_median": round(float(np.median(coal_ns)) / 1000.0, 2),
        "realtime_factor": round(dt * 1e6 / step_med, 1),
    }


def _timed(
    sims: Sequence[Simulation], step: Callable[[], None], obstacles: Obstacles, steps: int, warmup: int
) -> dict[str, float]:
    floors = [KernelFloor(sim) for sim in sims]
    coals = [CoalReference(sim, obstacles) for sim in sims]

    def floor_all() -> None:
        for floor in floors:
            floor()

    def coal_all() -> None:
        for coal in coals:
            coal()

    return _figures(*_interleaved_timings(step, floor_all, coal_all, steps, warmup), sims[0].params.dt)


def compiled() -> bool:
    """Whether the kernels run compiled (False under ``NUMBA_DISABLE_JIT=1``)."""
    from numba.core import config

    return not config.DISABLE_JIT


def time_case(
    robot: robot_model.RobotModel, case: Case, steps: int, warmup: int, seed: int, limits: str = "off"
) -> dict[str, float | int | str]:
    """Warm up, then time ``steps`` steps, as many floors and coal references, interleaved."""
    obstacles = bench_obstacles(robot, case.obstacles, seed)
    names = case.objective.split("+")
    sims = [_line_sim(robot, bench_objective(n, case.obstacles), obstacles, limits) for n in names]
    resets = 0
    qp_ns: list[float] = []
    filters = [sim.qp for sim in sims if sim.qp is not None]

    def step_all() -> None:
        nonlocal resets
        for sim in sims:
            try:
                sim.step()
            except SimulationDiverged:
                sim.reset()
                resets += 1
        if filters:
            qp_ns.append(sum(f.solve_s for f in filters) * 1e9)

    figures = _timed(sims, step_all, obstacles, steps, warmup)
    if filters:  # the solver's share: proxsuite's update + solve, timed inside the step
        qp_med = float(np.median(qp_ns[-steps:])) / 1000.0
        figures["qp_solve_us_median"] = round(qp_med, 2)
        figures["qp_share"] = round(qp_med / figures["step_us_median"], 3)
    return {
        "obstacles": case.obstacles,
        "objective": case.objective,
        "arms": case.arms,
        **figures,
        "steps": steps,
        "diverged_resets": resets,
        "jit": compiled(),
    }


def time_server_core(
    robot: robot_model.RobotModel, n_obstacles: int, steps: int, warmup: int, seed: int
) -> dict[str, float | int | str]:
    """``SimCore.step()`` of the server in compare mode (two arms, the loop task), vs two floors.

    Uses the server's own settings (escape velocity with v_m scaled as in :func:`bench_objective`,
    reciprocal ghost), so it includes everything the server's loop does per step except the
    wall-clock pacing: both arms, the run statistics and the plotted history row.
    """
    from app.core.scenes import Obstacle
    from app.core.settings import Settings
    from app.core.simcore import SimCore

    obstacles = bench_obstacles(robot, n_obstacles, seed)
    f = min(1.0, 10.0 / max(n_obstacles, 1))
    settings = Settings(v_m=20.0 * f, length_scale=ESCAPE_LENGTH_SCALE, task="loop", compare=ReciprocalDistance.name)
    gui = tuple(
        Obstacle(tuple(map(float, c)), float(r)) for c, r in zip(obstacles.centres, obstacles.radii, strict=True)
    )
    core = SimCore(robot, settings, gui)  # type: ignore[arg-type]
    resets = 0

    def step() -> None:
        nonlocal resets
        try:
            core.step()
        except SimulationDiverged:
            core.reset()
            resets += 1

    figures = _timed(core.sims(), step, obstacles, steps, warmup)
    return {
        "obstacles": n_obstacles,
        "objective": f"server-core:{settings.method}+{settings.compare}",
        "arms": 2,
        **figures,
        "steps": steps,
        "diverged_resets": resets,
        "jit": compiled(),
    }


def paper_run(robot: robot_model.RobotModel) -> dict[str, float | bool]:
    """Wall time of ``Simulation.run`` for section 6.2 (the core of ``run benchmark``)."""
    t0 = time.perf_counter()
    sim = Simulation(robot, SimParams(), Obstacles.of([[0.0, -0.06, 0.6]]))
    sim.trajectory = Line(tuple(sim.trajectory.point))  # type: ignore[attr-defined]
    t1 = time.perf_counter()
    duration = sim.trajectory.duration + 2.0  # type: ignore[attr-defined]
    sim.run(duration)
    t2 = time.perf_counter()
    err_mm = sim.recorder.view("error") * 1000.0
    return {
        "sim_s": round(duration, 3),
        "steps": sim.steps,
        "run_wall_s": round(t2 - t1, 3),
        "setup_wall_s": round(t1 - t0, 3),
        "max_error_mm": round(float(err_mm.max()), 4),
        "jit": compiled(),
    }


COLD_START_SNIPPET = """
import time
t0 = time.perf_counter()
from robot import model as rm
from robot.sim import Obstacles, Simulation
sim = Simulation(rm.load(), obstacles=Obstacles.of([[0.0, -0.06, 0.6]]))
t1 = time.perf_counter()
sim.step()
print(time.perf_counter() - t1, t1 - t0)
"""


def cold_start() -> dict[str, float]:
    """First step of a fresh process, with an empty and then a warm compilation cache [s]."""
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, LWA4_AVOID_CACHE_DIR=cache)
        env.pop("NUMBA_CACHE_DIR", None)
        for label in ("empty_cache", "warm_cache"):
            res = subprocess.run(
                [sys.executable, "-c", COLD_START_SNIPPET], env=env, capture_output=True, text=True, check=True
            )
            first_step, imports = res.stdout.split()
            out[f"first_step_s_{label}"] = round(float(first_step), 3)
            out[f"import_and_load_s_{label}"] = round(float(imports), 3)
    return out


def machine() -> dict[str, object]:
    """What the figures were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pinocchio": pin.__version__,
        "numba": numba.__version__,
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


def cases_for(obstacle_counts: Sequence[int], objectives: Sequence[str], arms: Sequence[int]) -> list[Case]:
    """One-arm cases for every objective; two-arm cases pair the escape velocity with each baseline."""
    out = []
    for n in obstacle_counts:
        if 1 in arms:
            out += [Case(n, name, 1) for name in objectives]
        if 2 in arms:
            base = [name for name in objectives if name != EscapeVelocity.name] or [ReciprocalDistance.name]
            out += [Case(n, f"{EscapeVelocity.name}+{name}", 2) for name in base]
    return out


def format_table(rows: list[dict[str, float | int | str]]) -> str:
    head = (
        f"{'obst':>4}  {'objective':<40} {'arms':>4}  {'step med':>8}  {'step p90':>8}  "
        f"{'floor':>7}  {'ratio':>5}  {'coal':>7}  {'RT @1kHz':>8}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['obstacles']:>4}  {r['objective']!s:<40} {r['arms']:>4}  {r['step_us_median']:>8.1f}  "
            f"{r['step_us_p90']:>8.1f}  {r['floor_us_median']:>7.1f}  {r['ratio']:>5.2f}  "
            f"{r['coal_distances_us_median']:>7.1f}  {r['realtime_factor']:>8.1f}"
            + (f"   ({r['diverged_resets']} resets)" if r["diverged_resets"] else "")
            + (f"   (QP solve {r['qp_solve_us_median']:.1f} us, {r['qp_share']:.0%})" if "qp_share" in r else "")
        )
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    if not 10 <= args.steps <= MAX_STEPS or not 0 <= args.warmup <= MAX_STEPS:
        raise InvalidParameter(
            f"--steps must be in [10, {MAX_STEPS}] and --warmup in [0, {MAX_STEPS}], got {args.steps}, {args.warmup}"
        )
    if not 0 <= args.seed < 2**63:
        raise InvalidParameter(f"--seed must be in [0, 2^63), got {args.seed}")
    if any(not 0 <= n <= 200 for n in args.obstacles):
        raise InvalidParameter(f"--obstacles must be in [0, 200], got {args.obstacles}")
    from app.core import robot_arg

    robot = (
        robot_model.load(geometry=args.geometry)
        if robot_arg.is_lwa4(args)
        else robot_arg.load(args.robot, args.geometry)
    )
    info = machine()
    print(f"machine: {info['cpu']}, {info['cores']} cores, load {info['load_average']}")
    path = "compiled (numba)" if compiled() else "plain Python (NUMBA_DISABLE_JIT=1)"
    print(f"step: {path}; {args.steps} timed steps per case after {args.warmup}")
    print(f"floor: {', '.join(FLOOR_CALLS)} (the step's own C++ calls); coal computeDistances beside it as a reference")
    rows = []
    progress: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    for case in cases_for(args.obstacles, args.objectives, args.arms):
        progress(f"  {case.obstacles} obstacles, {case.objective}, {case.arms} arm(s) ...")
        rows.append(time_case(robot, case, args.steps, args.warmup, args.seed, args.limit_avoidance))
    if args.server_core:
        for n in args.obstacles:
            progress(f"  {n} obstacles, server core (compare mode) ...")
            rows.append(time_server_core(robot, n, args.steps, args.warmup, args.seed))
    print(format_table(rows))
    result: dict[str, object] = {
        "machine": info,
        "limit_avoidance": args.limit_avoidance,
        "geometry": args.geometry,
        "floor": {
            "calls": list(FLOOR_CALLS),
            "what": "the C++ calls Simulation.step makes, back to back on a private pin.Data, at the same state",
        },
        "reference": "coal_distances_us_median: pin.computeDistances over the same primitive-obstacle pairs "
        "(what the compiled distance stage replaces); not part of the floor",
        "cases": rows,
    }
    if not args.no_paper_run:
        run = paper_run(robot)
        result["paper_6_2_run"] = run
        print(
            f"section 6.2 run: {run['sim_s']} s simulated ({run['steps']} steps) in {run['run_wall_s']} s wall "
            f"(+{run['setup_wall_s']} s set-up), max tracking error {run['max_error_mm']} mm"
        )
    if args.cold_start:
        cs = cold_start()
        result["cold_start"] = cs
        print(
            f"fresh process, first step: {cs['first_step_s_empty_cache']} s with an empty compilation cache, "
            f"{cs['first_step_s_warm_cache']} s with a warm one"
        )
    info["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0 if all(math.isfinite(float(r["step_us_median"])) for r in rows) else 1
