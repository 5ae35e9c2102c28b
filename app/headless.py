"""``serve --headless-steps N [--fail-on ...]``: the server's core without a browser, for CI.

The run is the server's own stepping core (:class:`app.core.simcore.SimCore`) on the chosen
scene and settings, ``N`` steps as fast as the machine goes; its summary (the JSON line the
command prints last) is read against the criteria of ``--fail-on``:

- ``collision``: the main arm touched an obstacle or itself (``collisions`` or
  ``self_collisions`` above 0);
- ``tracking-mm=X``: the largest tracking error exceeded ``X`` millimetres;
- ``limits``: a joint reached a position limit, ran faster than its speed limit or asked for
  more torque than its effort limit (``joint_limit_steps``, ``max_joint_speed_ratio > 1``,
  ``torque_over_steps``).

A broken criterion makes the command exit with status 1, naming it and the measured value.
This module imports neither viser nor the scene's mesh libraries.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from app.core.scenes import SCENES
from app.core.settings import ServeOptions
from robot.errors import InvalidParameter

if TYPE_CHECKING:  # the model loads inside run_headless (the CLI's parse stays light)
    from robot.model import RobotModel

CRITERIA = ("collision", "tracking-mm=<mm>", "limits")
"""The criteria ``--fail-on`` knows (comma-separated)."""


@dataclass(frozen=True)
class Criterion:
    """One ``--fail-on`` criterion.

    Attributes:
        name: "collision", "tracking-mm" or "limits".
        threshold: The largest tracking error allowed [mm] (tracking-mm only).
    """

    name: str
    threshold: float = math.nan

    def __str__(self) -> str:
        return f"{self.name}={self.threshold:g}" if self.name == "tracking-mm" else self.name


def parse_fail_on(text: str | None) -> tuple[Criterion, ...]:
    """The criteria of a ``--fail-on`` value such as ``"collision,tracking-mm=5,limits"``.

    Raises:
        InvalidParameter: an unknown criterion, or a tracking threshold that is not a
            positive finite number of millimetres.
    """
    if text is None or not text.strip():
        return ()
    out: list[Criterion] = []
    for raw in text.split(","):
        word = raw.strip()
        name, _, value = word.partition("=")
        name = name.strip()
        if name in ("collision", "limits") and not value:
            out.append(Criterion(name))
        elif name == "tracking-mm":
            try:
                mm = float(value)
            except ValueError:
                mm = math.nan
            if not (math.isfinite(mm) and mm > 0.0):
                raise InvalidParameter(f"--fail-on tracking-mm needs a positive number of mm, got {word!r}")
            out.append(Criterion(name, mm))
        else:
            raise InvalidParameter(f"--fail-on: unknown criterion {word!r}; known: {', '.join(CRITERIA)}")
    return tuple(out)


def verdict(summary: dict[str, Any], criteria: tuple[Criterion, ...]) -> list[str]:
    """The broken criteria of a headless summary, each with what was measured (empty: passed)."""
    broken: list[str] = []
    for c in criteria:
        if c.name == "collision":
            n, n_self = int(summary["collisions"]), int(summary["self_collisions"])
            if n or n_self:
                broken.append(f"collision ({n} with obstacles, {n_self} self-collisions)")
        elif c.name == "tracking-mm":
            e = float(summary["max_tracking_error_mm"])
            if not e <= c.threshold:  # NaN fails too
                broken.append(f"{c} (largest tracking error {e:g} mm)")
        elif c.name == "limits":
            steps, speed = int(summary["joint_limit_steps"]), float(summary["max_joint_speed_ratio"])
            torque = int(summary["torque_over_steps"])
            if steps or speed > 1.0 or torque:
                broken.append(
                    f"limits ({steps} steps at a position limit, peak speed {speed:g} of the limit, "
                    f"{torque} steps over an effort limit)"
                )
    return broken


def run_headless(options: ServeOptions, steps: int, robot: RobotModel | None = None) -> dict[str, Any]:
    """The CI mode: the server's simulation core, ``steps`` steps as fast as possible, on
    ``robot`` (``serve --robot``) or else the LWA4 with the tool the scene needs.

    Returns:
        The core's summary plus the scene, the geometry, ``first_step_s``: seconds from the
        start of this process to the end of its first step (the warm-start figure), and
        ``first_step_cpu_s``: the CPU time the process had used by then (which other jobs on
        a shared machine do not stretch).
    """
    if steps < 0:
        raise InvalidParameter(f"--headless-steps must be >= 0, got {steps}")
    from app.core.simcore import SimCore
    from robot import model as robot_model

    scene = SCENES[options.scene]
    if robot is None:
        robot = robot_model.load(geometry=options.geometry, tool=scene.setup.tool)
    core = SimCore(robot, options.settings, scene.obstacles, setup=scene.setup)
    t0 = time.perf_counter()
    first: float | None = None
    first_cpu: float | None = None
    if steps:
        core.step()
        first, first_cpu = _process_seconds(), time.process_time()
        core.run_steps(steps - 1)
    summary = core.summary(time.perf_counter() - t0)
    return summary | {
        "scene": options.scene,
        "geometry": options.geometry,
        "first_step_s": None if first is None else round(first, 3),
        "first_step_cpu_s": None if first_cpu is None else round(first_cpu, 3),
    }


def _process_seconds() -> float:
    """Wall time since this process started [s] (from /proc; the interpreter's start-up included)."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return uptime - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):  # not Linux: time since this module was imported
        return time.perf_counter() - _IMPORTED


_IMPORTED = time.perf_counter()
