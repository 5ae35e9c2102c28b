"""``lwa4-avoid study``: validate the options, run the batches, write the table, summary and figures."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from app.study import args as study_args
from app.study import figures, methods, report, scenes, store, tables
from app.study.engine import EngineReport, StudyConfig, run_study
from app.study.metrics import D_SAFE, ORIENTATION_DEG, TRACKING_MM, controller_of
from robot.errors import InvalidParameter, check_range
from robot.params import default, param

MAX_SCENES = 1_000_000
"""Most scenes per family."""
MAX_WORKERS = 1024
"""Most worker processes of the embedded cluster."""
GENERATOR_CONSTANTS = (
    "MIN_START_CLEARANCE", "REACH_MARGIN", "MIN_END_HEIGHT", "TOOL_RADIUS", "SPHERES_LINE_LENGTH", "SPHERES_COUNT",
    "SPHERES_RADIUS", "SPHERES_GAP", "PLANAR_SHIFT", "PLANAR_SHIFT_Y", "PLANAR_RADIUS", "FEEDING_SCALE",
    "FEEDING_SHIFT_X", "FEEDING_SHIFT_Y", "NOD_RANGES", "TURN_RANGES",
)  # fmt: skip
"""The generator's distributions (:mod:`app.study.scenes`), written into ``summary.json``."""


def _count(name: str, value: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= hi:
        raise InvalidParameter(f"{name} must be an integer in [1, {hi}], got {value!r}")
    return value


def skip_of(
    pairs: tuple[str, ...], chosen: tuple[methods.StudyMethod, ...], families: tuple[str, ...]
) -> tuple[tuple[str, str], ...]:
    """``METHOD:FAMILY`` words as validated ``(method, family)`` pairs.

    Raises:
        InvalidParameter: not ``METHOD:FAMILY``, or a method or family not in the study.
    """
    out = []
    labels = {m.label for m in chosen}
    for word in pairs:
        method, _, family = word.partition(":")
        if method not in labels or family not in families:
            raise InvalidParameter(f"skip must be METHOD:FAMILY of the study's methods and families, got {word!r}")
        out.append((method, family))
    return tuple(sorted(set(out)))


def config_of(ns: argparse.Namespace) -> tuple[StudyConfig, tuple[methods.StudyMethod, ...], Path]:
    """The validated study, its methods and its folder.

    Raises:
        InvalidParameter: a count, seed, family, method name, duration, worker count or timeout out of range.
    """
    quick = bool(ns.quick)
    if ns.scenes is not None:
        n = ns.scenes
    else:
        n = study_args.QUICK_SCENES if quick else study_args.DEFAULT_SCENES
    families = tuple(ns.families) if ns.families else scenes.FAMILIES
    for f in families:
        scenes.check_family(f)
    if len(set(families)) != len(families):
        raise InvalidParameter(f"families must not repeat, got {list(families)}")
    chosen = methods.select(methods.check_methods(tuple(ns.methods) if ns.methods else None))
    duration = ns.duration if ns.duration is not None else (study_args.QUICK_DURATION if quick else default("duration"))
    config = StudyConfig(
        seed=scenes.check_seed(ns.seed),
        scenes=_count("scenes", n, MAX_SCENES),
        families=tuple(f for f in scenes.FAMILIES if f in families),
        methods=tuple(m.label for m in chosen),
        duration=param("duration").check(duration),
        dt=default("dt"),
        batch_size=_count("batch_size", ns.batch_size, MAX_SCENES),
        skip=skip_of(ns.skip or (), chosen, families),
    )
    if ns.workers is not None:
        _count("workers", ns.workers, MAX_WORKERS)
    check_range("timeout", ns.timeout, 0.0, 600.0, lo_open=True, unit="s")
    folder = ns.out or (study_args.QUICK_OUT if quick else study_args.DEFAULT_OUT)
    return config, chosen, Path(folder)


def parameters(config: StudyConfig, chosen: tuple[methods.StudyMethod, ...]) -> dict[str, Any]:
    """Every fixed parameter of the study, for ``summary.json``."""
    probe = {f: scenes.generate(config.seed, f, 0) for f in config.families}
    return {
        "methods": methods.parameters(chosen),
        "controller": {f: asdict(controller_of(s)) for f, s in probe.items()},
        "geometry": "fitted (with its self-collision pairs; the spoon's in feeding)",
        "plant": {"joint_limits": "flag", "torque_limits": "flag", "dt_s": config.dt},
        "success": {
            "tracking_mm": TRACKING_MM,
            "orientation_deg": f"{ORIENTATION_DEG} (feeding: the bowl level)",
            "position_limits": "no step at or past a limit",
            "speed_and_torque_ratio": "<= 1",
            "collision": "no pair of the fitted geometry below 0, no self pair below 0",
            "divergence": "none",
        },
        "d_safe_m": D_SAFE,
        "generator": {name: getattr(scenes, name) for name in GENERATOR_CONSTANTS},
    }


def command_of(config: StudyConfig, folder: Path) -> str:
    """The command line that makes this study."""
    return (
        f"lwa4-avoid study --seed {config.seed} --scenes {config.scenes} --families {','.join(config.families)} "
        f"--methods {','.join(config.methods)} --duration {config.duration:g} --batch-size {config.batch_size}"
        + (f" --skip {','.join(f'{m}:{f}' for m, f in config.skip)}" if config.skip else "")
        + f" --out {folder}"
    )


def _clean(x: Any) -> Any:
    """JSON-ready: NaN as null, tuples as lists."""
    if isinstance(x, float):
        return None if not math.isfinite(x) else x
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def print_table(summary: dict[str, Any], config: StudyConfig) -> None:
    """Success and clear rates per method and scope, and the claim's verdicts."""
    scopes = [*config.families, "all", "on_path"]
    print("success [clear] per method, on-path scenes apart:")
    print(f"{'method':18s}" + "".join(f"{s:>20s}" for s in scopes))
    for m in config.methods:
        cells = []
        for s in scopes:
            r = summary["per_method"][s][m]
            ok = r["success"]["k"]
            cells.append(f"{ok}/{r['runs']} [{r['clear']['k']}]" if r["runs"] else "-")
        print(f"{m:18s}" + "".join(f"{c:>20s}" for c in cells))
    for t in summary["claim"]["tests"]:
        print(
            f"claim, {t['escape_velocity']} vs reciprocal: {t['verdict']} (clear {t['clear_rate']}, tracked {t['tracked_rate']})"
        )


def previous_engines(folder: Path) -> list[dict[str, Any]]:
    """How the batches already in ``folder`` were run (from its ``summary.json``, if any)."""
    path = folder / "summary.json"
    if not path.exists():
        return []
    old = json.loads(path.read_text()).get("engine", [])
    return list(old) if isinstance(old, list) else [old]


def main(ns: argparse.Namespace) -> int:
    """Run (or resume) the study and write its folder."""
    config, chosen, folder = config_of(ns)
    t0 = time.perf_counter()
    engine: EngineReport = run_study(
        config, chosen, folder, ns.scheduler, ns.workers, ns.timeout, progress=ns.progress, fresh=ns.fresh
    )
    table = store.merged(folder)
    expected = config.runs()
    if table.num_rows != expected:
        raise InvalidParameter(f"out: {folder} holds {table.num_rows} runs, expected {expected}; rerun with --fresh")
    store.write_runs(folder, table)
    summary = report.summarize(table, list(config.families), list(config.methods))
    engines = [] if ns.fresh else previous_engines(folder)
    if engine.batches_run:
        engines.append({**asdict(engine), "cpu_count": os.cpu_count(), "elapsed_s": round(time.perf_counter() - t0, 2)})
    out = {
        "command": command_of(config, folder),
        "config": config.as_json(),
        "parameters": parameters(config, chosen),
        "engine": engines,
        "run_wall_s_total": round(sum(table.column("wall_s").to_pylist()), 2),
        **summary,
    }
    (folder / "summary.json").write_text(json.dumps(_clean(out), indent=1) + "\n")
    (folder / "tables.md").write_text(tables.markdown(out, list(config.families), list(config.methods)))
    figures.draw_all(summary, table, list(config.families), list(config.methods), folder)
    print_table(summary, config)
    print(
        f"{table.num_rows} runs in {folder} ({engine.batches_run} of {engine.batches_total} batches run now)",
        file=sys.stderr,
    )
    return 0
