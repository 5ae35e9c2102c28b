"""``lwa4-avoid run <experiment>``: options, their validation, and the outputs of each experiment.

Every option is checked at this boundary, before any run starts or any file is written,
against the parameter table :mod:`robot.params`; where this command accepts less than the
library, the narrower range is written as an explicit narrowing of the table's row.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from app.experiments.barrier import barrier_qp
from app.experiments.feeding import feeding
from app.experiments.length_scale import sweep_lambda
from app.experiments.moving import moving_obstacle
from app.experiments.paper import benchmark, planar_two_obstacles, sweep_speed, sweep_vm
from app.experiments.results import Experiment
from app.experiments.specs import (
    LINE_LENGTH,
    LINE_PEAK_SPEED,
    LINE_RAMP,
    PRESETS,
    READINGS,
    RUN_ALL,
    Options,
    Reading,
)
from app.experiments.summary import table, write_csv, write_json
from robot import controller as ctl
from robot.errors import InvalidParameter, check_range
from robot.objectives import METHODS
from robot.params import Param, param

RUNNERS: dict[str, Callable[[Options], Experiment]] = {
    "planar-two-obstacles": planar_two_obstacles,
    "benchmark": benchmark,
    "sweep-vm": sweep_vm,
    "sweep-speed": sweep_speed,
    "sweep-lambda": sweep_lambda,
    "moving-obstacle": moving_obstacle,
    "feeding": feeding,
    "barrier-qp": barrier_qp,
}
"""The function of each experiment."""

HOLDS_THE_TIP = tuple(name for name, preset in PRESETS.items() if not preset.speed)
"""Experiments whose task holds the tip still (section 6.1): a cruise speed has no meaning there."""

DT = param("dt").narrow(hi=0.01)
"""Step accepted here: at most 10 ms (the table allows 50 ms for interactive use) [s]."""
DURATION = param("duration").narrow(hi=600.0)
"""Simulated time per run accepted here: at most 10 min [s]."""
V_REF = replace(param("v_ref"), lo_open=True)
"""Escape speeds of the threshold search: the table's range without 0 (a zero speed never
keeps link two clear, so it cannot bound the threshold) [m/s]."""
LINE_SPEED = param("task_speed").narrow(hi=LINE_PEAK_SPEED)
"""Cruise speeds the section 6.2 line reaches: above length / ramp its trapezoid is capped."""
CLEARANCE_MAX_MM = 1000.0
"""Largest ``--clearance-mm`` (not a library parameter: only the threshold search uses it) [mm]."""


def _check_all(p: Param, values: tuple[float, ...] | None, label: str) -> None:
    for v in values or ():
        p.check(v, label)


def _check_speed(experiment: str, speeds: tuple[float, ...] | None) -> None:
    """Refuse a ``--speed`` where it would be ignored or silently capped."""
    if speeds is None:
        return
    holds = [e for e in HOLDS_THE_TIP if experiment in (e, "all")]
    if holds:
        raise InvalidParameter(
            f"--speed does not apply to {holds[0]}: section 6.1 holds the tip still"
            + (" (run the line experiments one by one to set their speed)" if experiment == "all" else "")
        )
    _check_all(param("task_speed"), speeds, "speed")
    for v in speeds:
        try:
            LINE_SPEED.check(v, "speed")
        except InvalidParameter as exc:
            raise InvalidParameter(
                f"{exc}: the {LINE_LENGTH:g} m line with {LINE_RAMP:g} s ramps peaks at "
                f"length / ramp = {LINE_SPEED.hi:g} m/s"
            ) from None


def options_of(args: argparse.Namespace) -> Options:
    """Validate the parsed options.

    Raises:
        InvalidParameter: any value out of range, an unknown method, or ``--speed`` where the
            experiment would ignore it or the line could not reach it.
    """
    param("kp").check(args.kp)
    param("kv").check(args.kv)
    param("kn").check(args.kn)
    DT.check(args.dt)
    if args.duration is not None:
        DURATION.check(args.duration)
    _check_all(param("v_m"), args.vm, "vm")
    _check_all(param("length_scale"), args.lam, "lambda")
    _check_speed(args.experiment, args.speed)
    _check_all(V_REF, args.vref, "vref")
    check_range("clearance-mm", args.clearance_mm, 0.0, CLEARANCE_MAX_MM, unit="mm")
    if int(args.jobs) < 1:
        raise InvalidParameter(f"jobs must be at least 1, got {args.jobs}")
    for m in args.method or ():
        if m not in METHODS:
            raise InvalidParameter(f"method must be one of {sorted(METHODS)}, got {m!r}")
    reading = reading_options(args)
    controller = ctl.ControllerParams(
        kp=args.kp, kv=args.kv, kn=args.kn, compensation=args.compensation, limits=reading.limit_avoidance
    )
    return Options(
        controller=controller,
        dt=float(args.dt),
        duration=args.duration,
        vm=args.vm,
        lam=args.lam,
        speed=args.speed,
        methods=args.method,
        joint_limits=reading.joint_limits,
        vref=tuple(args.vref),
        clearance_mm=float(args.clearance_mm),
        jobs=int(args.jobs),
        progress=not args.quiet,
        torque_limits=reading.torque_limits,
        geometry=reading.geometry,
    )


def reading_options(args: argparse.Namespace) -> Reading:
    """The limit and geometry options: ``--reading``'s, each overridden by its own option if given.

    Raises:
        InvalidParameter: an unknown reading or value (argparse's choices already refuse them
            on the command line; this guards a namespace built another way).
    """
    name = getattr(args, "reading", "paper")
    if name not in READINGS:
        raise InvalidParameter(f"reading must be one of {', '.join(READINGS)}, got {name!r}")
    base = READINGS[name]
    given = {
        "limit_avoidance": getattr(args, "limit_avoidance", None),
        "joint_limits": getattr(args, "joint_limits", None),
        "torque_limits": getattr(args, "torque_limits", None),
        "geometry": getattr(args, "geometry", None),
    }
    choices = {
        "limit_avoidance": ("off", "on"),
        "joint_limits": ("flag", "clamp"),
        "torque_limits": ("flag", "saturate"),
        "geometry": ("paper", "fitted"),
    }
    for key, value in given.items():
        if value is not None and value not in choices[key]:
            flag = key.replace("_", "-")
            raise InvalidParameter(f"{flag} must be one of {', '.join(choices[key])}, got {value!r}")
    return replace(base, **{k: v for k, v in given.items() if v is not None})


def write_outputs(exp: Experiment, out: Path, total_wall_s: float) -> dict[str, Any]:
    """Figures, CSVs and ``summary.json`` of one experiment into ``out``."""
    from app.experiments import figures  # matplotlib loads only when there is something to draw

    out.mkdir(parents=True, exist_ok=True)
    csv_dir = out / "csv"
    csv_dir.mkdir(exist_ok=True)
    for res in exp.results:
        write_csv(csv_dir / f"{res.summary['label']}.csv", res)
    summary = {
        "experiment": exp.name,
        "params": exp.params,
        "runs": [r.summary for r in exp.results],
        "wall_s": round(total_wall_s, 2),
        **exp.tables,
    }
    write_json(out / "summary.json", summary)
    figures.draw(exp.name, exp.results, exp.tables, out)
    return summary


def run_experiment(name: str, opts: Options, out: Path) -> dict[str, Any]:
    """Run one experiment, write its outputs and print its table."""
    t0 = time.perf_counter()
    exp = RUNNERS[name](opts)
    summary = write_outputs(exp, out, time.perf_counter() - t0)
    print(table(summary))
    print(f"{name}: {summary['wall_s']:.1f} s wall, outputs in {out}")
    return summary


def run_all(opts: Options, out: Path) -> None:
    """Every experiment of ``RUN_ALL`` into its own sub-folder of ``out``, then ``tables.txt`` and ``all.json``."""
    t0 = time.perf_counter()
    walls = {}
    tables = []
    for name in RUN_ALL:
        summary = run_experiment(name, opts, out / name)
        walls[name] = summary["wall_s"]
        tables.append(table(summary))
        for key in ("planar_balance", "threshold"):
            if key in summary:
                tables.append(f"{key}:\n" + "\n".join(json.dumps(row) for row in summary[key]))
    total = time.perf_counter() - t0
    (out / "tables.txt").write_text("\n\n".join(tables) + "\n")
    info = {
        "experiments": walls,
        "total_wall_s": round(total, 1),
        "cpu_count": os.cpu_count(),
        "jobs": opts.jobs,
        "python": sys.version.split()[0],
    }
    (out / "all.json").write_text(json.dumps(info, indent=1) + "\n")
    print(f"all: {total:.1f} s wall on {os.cpu_count()} cores ({opts.jobs} jobs), outputs in {out}")


def main(args: argparse.Namespace) -> int:
    """``lwa4-avoid run``."""
    if args.experiment in ("arms", "scene"):
        from app.experiments import arms

        return arms.main(args)
    if str(getattr(args, "robot", "lwa4")) != "lwa4":
        raise InvalidParameter(
            f"--robot {args.robot}: the paper's experiments are placed in the LWA4's coordinates; "
            "`run arms --robot NAME` runs the 6.2 benchmark and the feeding scene relative to the arm's own start"
        )
    opts = options_of(args)
    if args.experiment == "all":
        run_all(opts, args.out or Path("out"))
    else:
        run_experiment(args.experiment, opts, args.out or Path("out") / args.experiment)
    return 0
