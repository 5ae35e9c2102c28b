"""The simulation thread: one loop, locked to the wall clock, that runs the stepping core.

Data flow is one-way. GUI callbacks never touch a :class:`robot.sim.Simulation`:
they publish a new frozen :class:`app.core.settings.Settings`, a new obstacle tuple or a
target goal into locked slots, or queue a command (pause, step, reset). The thread reads the
slots once per step, owns the :class:`app.core.simcore.SimCore` (and each simulation's own
``pin.Data``), and publishes a :class:`Published` record of copied snapshots after every batch
of steps; readers take that reference and never see it change.

Timing: the loop runs at the simulation's rate (1 kHz for dt = 1 ms) against
``time.perf_counter``. Every tick it runs the steps that are due, in one batch (so that two
arms at ~0.3 ms a step each still keep up), then sleeps until the next tick. When it falls
behind it catches up at most ``max_lag_s`` of simulated time at once and drops the rest: it
then runs slower than real time and says so (``Status.realtime`` is False, the real-time
factor is measured over the last second).
"""

from __future__ import annotations

import collections
import itertools
import logging
import math
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field, replace

from app.core.scenes import Obstacle
from app.core.settings import Settings
from app.core.simcore import RunStats, SimCore
from robot.sim import Snapshot

log = logging.getLogger("lwa4_avoid.sim")


@dataclass(frozen=True)
class Status:
    """How the loop is doing (shown in the page's status panel)."""

    running: bool = False
    paused: bool = False
    failure: str | None = None
    """Message of the exception that stopped the loop, or None."""
    realtime: bool = True
    """False while the loop cannot keep up and runs slower than real time."""
    rtf: float = 0.0
    """Real-time factor over the last second (simulated s per wall s)."""
    loop_hz: float = 0.0
    """Simulation steps per wall-clock second over the last second [Hz]."""
    step_us: float = 0.0
    """Mean wall time of one step of all arms [us]."""
    dropped_s: float = 0.0
    """Simulated time given up so far to stay responsive [s]."""


@dataclass(frozen=True)
class Published:
    """What the thread hands to readers after each batch; never mutated."""

    main: Snapshot
    ghost: Snapshot | None
    settings: Settings
    obstacles: tuple[Obstacle, ...]
    status: Status
    stats: RunStats
    goal: tuple[float, float, float]
    path: tuple[tuple[float, float, float], tuple[float, float, float]] | None
    """End points of the line task's path [m], None for the other tasks."""
    wall: float = field(default_factory=time.perf_counter)


class SimThread:
    """Runs a :class:`SimCore` in a background thread at the simulation's rate.

    Args:
        core: The simulations to run (the thread owns it from :meth:`start` on).
        tick_s: Wall-clock period of one batch of steps [s].
        max_lag_s: Largest debt of simulated time the loop catches up at once [s].
    """

    def __init__(self, core: SimCore, tick_s: float = 0.004, max_lag_s: float = 0.1) -> None:
        self.core = core
        self.tick_s = tick_s
        self.max_lag_s = max_lag_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._settings: Settings | None = None
        self._obstacles: tuple[Obstacle, ...] | None = None
        self._goal: tuple[float, float, float] | None = None
        self._version = 0
        self._seen = 0
        self._commands: queue.SimpleQueue[tuple[str, int]] = queue.SimpleQueue()
        self._paused = False
        self._failure: str | None = None
        self._status = Status()
        self._window: collections.deque[tuple[float, float, int, float]] = collections.deque()
        self._dropped = 0.0
        self.latest: Published = self._publish(Status())

    # ------------------------------------------------------------------ slots (any thread)
    def set_settings(self, settings: Settings) -> None:
        """Publish new settings; the next step uses them."""
        with self._lock:
            self._settings = settings
            self._version += 1

    def set_obstacles(self, obstacles: tuple[Obstacle, ...]) -> None:
        with self._lock:
            self._obstacles = tuple(obstacles)
            self._version += 1

    def set_goal(self, goal: tuple[float, float, float]) -> None:
        with self._lock:
            self._goal = goal
            self._version += 1

    def pause(self) -> None:
        self._commands.put(("pause", 0))

    def resume(self) -> None:
        self._commands.put(("resume", 0))

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps while paused."""
        self._commands.put(("step", int(n)))

    def reset(self) -> None:
        """Back to t = 0 (also clears a failure)."""
        self._commands.put(("reset", 0))

    @property
    def status(self) -> Status:
        return self._status

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if self.alive:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="lwa4-sim", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> bool:
        """Ask the loop to end and join it; True if it ended within ``timeout`` [s]."""
        self._stop.set()
        if self._thread is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    # ------------------------------------------------------------------ loop (sim thread)
    def _take_slots(self) -> None:
        if self._version == self._seen:
            return
        with self._lock:
            settings, obstacles, goal = self._settings, self._obstacles, self._goal
            self._settings = self._obstacles = self._goal = None
            self._seen = self._version
        core = self.core
        if settings is not None:
            core.apply(settings)
        if obstacles is not None:
            core.set_obstacles(obstacles)
        if goal is not None:
            core.set_goal(goal)

    def _guarded_step(self) -> bool:
        """One step; on any exception log it with its traceback, pause, keep the message."""
        try:
            self._take_slots()
            self.core.step()
            return True
        except Exception as exc:  # the loop must survive anything a step raises
            log.error("simulation step failed:\n%s", traceback.format_exc())
            self._failure = f"{type(exc).__name__}: {exc}"
            self._paused = True
            return False

    def _commands_pending(self) -> int:
        """Apply queued commands; returns the steps asked for by "step" commands."""
        steps = 0
        while True:
            try:
                cmd, arg = self._commands.get_nowait()
            except queue.Empty:
                return steps
            if cmd == "pause":
                self._paused = True
            elif cmd == "resume":
                self._paused = self._failure is not None
            elif cmd == "step" and self._failure is None:
                steps += arg
            elif cmd == "reset":
                try:
                    self._take_slots()
                    self.core.reset()
                    if self._failure is not None:  # the failure paused the loop: run again
                        self._paused = False
                    self._failure = None
                except Exception as exc:
                    log.error("reset failed:\n%s", traceback.format_exc())
                    self._failure = f"{type(exc).__name__}: {exc}"

    def _run(self) -> None:
        try:
            self._loop()
        except Exception:  # a bug outside a step: say so instead of dying silently
            log.error("simulation loop stopped:\n%s", traceback.format_exc())
            self._status = replace(self._status, running=False, failure="the simulation loop stopped (see the log)")
            self.latest = replace(self.latest, status=self._status)
            return
        self._status = replace(self._status, running=False)
        self.latest = replace(self.latest, status=self._status)

    def _loop(self) -> None:
        rate = 1.0 / self.core.main.params.dt
        anchor_wall = time.perf_counter()
        anchor_steps = 0  # steps run since the anchor
        last_drop = -math.inf
        behind = False
        while not self._stop.is_set():
            extra = self._commands_pending()
            t_batch = time.perf_counter()
            n_done = 0
            for _ in range(extra):
                if not self._guarded_step():
                    break
                n_done += 1
            if self._paused or self._failure is not None:
                anchor_wall, anchor_steps = time.perf_counter(), 0
                self._account(t_batch, n_done, realtime=True)
                self._stop.wait(0.01)
                continue
            rate = 1.0 / self.core.main.params.dt
            now = time.perf_counter()
            due = int((now - anchor_wall) * rate) - anchor_steps
            max_lag = max(int(self.max_lag_s * rate), 1)
            if due > max_lag:  # too far behind: drop the debt, run slower than real time
                self._dropped += (due - max_lag) / rate
                anchor_steps += due - max_lag
                due = max_lag
                last_drop = now
            behind = now - last_drop < 1.0
            for _ in range(due):
                if not self._guarded_step():
                    break
                n_done += 1
            anchor_steps += due
            self._account(t_batch, n_done, realtime=not behind)
            next_wall = anchor_wall + (anchor_steps + max(self.tick_s * rate, 1)) / rate
            self._stop.wait(max(next_wall - time.perf_counter(), 0.0))

    def _account(self, t_batch: float, n_done: int, realtime: bool) -> None:
        now = time.perf_counter()
        busy = now - t_batch
        self._window.append((now, self.core.main.t, n_done, busy))
        while self._window and now - self._window[0][0] > 1.0:
            self._window.popleft()
        w0, sim0 = self._window[0][0], self._window[0][1]
        span = now - w0
        n_steps = sum(x[2] for x in itertools.islice(self._window, 1, None))
        busy_s = sum(x[3] for x in itertools.islice(self._window, 1, None))
        rtf = (self.core.main.t - sim0) / span if span > 0.2 else self._status.rtf
        status = Status(
            running=True,
            paused=self._paused,
            failure=self._failure,
            realtime=realtime,
            rtf=rtf,
            loop_hz=n_steps / span if span > 0.2 else self._status.loop_hz,
            step_us=busy_s / n_steps * 1e6 if n_steps else self._status.step_us,
            dropped_s=self._dropped,
        )
        self._status = status
        self.latest = self._publish(status)

    def _publish(self, status: Status) -> Published:
        return publish(self.core, status)


def publish(core: SimCore, status: Status) -> Published:
    """A :class:`Published` record of copied snapshots of ``core`` (the thread's, or a recorder's)."""
    return Published(
        main=core.main.snapshot(),
        ghost=core.ghost.snapshot() if core.ghost is not None else None,
        settings=core.settings,
        obstacles=core.obstacles,
        status=status,
        stats=replace(core.stats),
        goal=core.goal,
        path=core.path(),
    )
