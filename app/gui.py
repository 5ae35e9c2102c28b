"""The control panel, live plots and status panel of the page.

Callbacks run in viser's thread pool. They never touch a simulation: every change goes
through :class:`Actions` (implemented by :class:`app.server.App`), which builds a new frozen
settings object or obstacle tuple and publishes it to the simulation thread. A value set from
the server side (``handle.value = ...``) also fires the callbacks, with ``event.client`` None:
those are ignored, so that syncing the panel never loops back.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import viser

from app.core.ranges import OBSTACLE_COORDINATE, OBSTACLE_RADIUS, RANGES
from app.core.scenes import MAX_GUI_OBSTACLES, SCENES, Obstacle
from app.core.settings import BASELINES, Settings
from app.core.simcore import History
from app.core.tasks import TASKS
from app.sim_thread import Published
from app.wire import PLOT_COLUMNS, PLOT_WINDOW_S, decimate_minmax, send_plot
from robot import description as desc
from robot.objectives import METHODS
from robot.params import Param

FloatArray = npt.NDArray[np.float64]

LINK_COLOURS = ("#7f7f7f", "#d62728", "#1f77b4", "#2ca02c", "#9467bd")
SPOON = "spoon"
"""The spoon's report group (``robot.description.SPOON_LINK``): plotted when the arm carries it."""
JOINT_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")

SLIDERS: dict[str, tuple[str, float, str]] = {
    # field: (label, step, hint)
    "v_m": ("v_m [m/s]", 0.1, "Largest escape speed of Eq. (18)."),
    "length_scale": ("lambda [m]", 0.005, "Decay length of exp(-d / lambda), Eq. (18); the paper's exp(-d) is 1 m."),
    "match_distance": (
        "equal escape speed at d_ref [m]",
        0.005,
        "Baseline gain rule: each baseline asks for the escape velocity's speed at d_ref "
        "(not the paper runs' rule, equal initial null-space speed).",
    ),
    "kp": ("Kp [1/s²]", 1.0, "Task position gain of Eq. (11)."),
    "kv": ("Kv [1/s]", 1.0, "Task velocity gain of Eq. (11)."),
    "kn": ("K_N [1/s]", 1.0, "Null-space velocity gain of Eq. (13)."),
    "damping": ("damping [m]", 0.005, "Largest damping of the pseudo-inverse, reached at a singularity."),
    "task_speed": ("task speed [m/s]", 0.01, "Cruise speed of the line tasks."),
    "cbf_k1": ("barrier k1 [1/s]", 1.0, "cbf-qp: damping of d_dd + k1 d_dot + k2 (d - d_safe) >= 0."),
    "cbf_k2": ("barrier k2 [1/s²]", 1.0, "cbf-qp: stiffness of the barrier (k1 = 2 sqrt(k2): critically damped)."),
    "d_safe": ("d_safe [m]", 0.005, "cbf-qp: the clearance the QP keeps to every obstacle."),
    "cbf_influence": ("barrier influence [m]", 0.01, "cbf-qp: pairs closer than this enter the QP."),
}

OBSTACLE_SLIDERS: dict[str, Param] = {
    "x": OBSTACLE_COORDINATE.narrow(-1.0, 1.0),
    "y": OBSTACLE_COORDINATE.narrow(-1.0, 1.0),
    "z": OBSTACLE_COORDINATE.narrow(0.0, 1.5),
    "radius": OBSTACLE_RADIUS.narrow(0.0, 0.3),
}
"""Slider spans of the selected obstacle (around the arm's reach); a dragged obstacle may go
further, up to the page's obstacle bounds."""


class Actions(Protocol):
    """What the panel can ask for; each call only publishes into the simulation thread."""

    def change(self, **changes: Any) -> str | None:
        """New settings; returns an error message if a value was refused."""
        ...

    def restore_defaults(self) -> None: ...
    def pause(self, paused: bool) -> None: ...
    def step(self) -> None: ...
    def reset(self) -> None: ...
    def add_obstacle(self) -> int | None: ...
    def remove_obstacle(self, uid: int) -> None: ...
    def edit_obstacle(self, uid: int, centre: tuple[float, float, float], radius: float) -> str | None: ...
    def load_scene(self, name: str) -> None: ...
    def obstacle_items(self) -> list[tuple[int, Obstacle]]: ...
    def download_csv(self, client: viser.ClientHandle) -> None: ...
    def record(self, seconds: float, client: viser.ClientHandle) -> None: ...


def clamp_value(name: str, value: float) -> tuple[float, str | None]:
    """Clamp a GUI number to its range; returns the value and why it was changed (or None)."""
    row = RANGES[name]
    lo, hi, unit = row.lo, row.hi, row.unit
    label = SLIDERS[name][0]
    if not math.isfinite(value):
        return lo, f"{label} must be finite: set to {lo:g} {unit}"
    if value < lo or value > hi:
        c = min(max(value, lo), hi)
        return c, f"{label} must be in [{lo:g}, {hi:g}] {unit}: clamped to {c:g}"
    return value, None


class Panel:
    """Builds every control once and keeps it in sync with the published state."""

    def __init__(
        self, server: viser.ViserServer | viser.ClientHandle, actions: Actions, settings: Settings, scene: str
    ) -> None:
        self.server = server
        self.actions = actions
        gui = server.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        self.status = gui.add_markdown("**starting...**")
        self.failure = gui.add_markdown("", visible=False)
        self.failure_reset = gui.add_button("Reset after failure", color="red", visible=False)
        self.failure_reset.on_click(lambda _: actions.reset())
        self.message = gui.add_markdown("", visible=False)
        self.sessions = gui.add_markdown("", visible=False)
        self.handles: dict[str, Any] = {}

        with gui.add_folder("Method"):
            self.method = gui.add_dropdown("method", tuple(METHODS), initial_value=settings.method)
            self._on_choice(self.method, "method")
            for name in ("v_m", "length_scale"):
                self._slider(name, settings)
            self.compare = gui.add_dropdown(
                "compare with",
                ("off", *BASELINES),
                initial_value=settings.compare,
                hint="A translucent ghost arm runs this baseline on the same task and obstacles.",
            )
            self._on_choice(self.compare, "compare")
            self._slider("match_distance", settings)
        with gui.add_folder("Barrier QP (cbf-qp)", expand_by_default=False):
            for name in ("d_safe", "cbf_k1", "cbf_k2", "cbf_influence"):
                self._slider(name, settings)
        with gui.add_folder("Controller"):
            for name in ("kp", "kv", "kn", "damping"):
                self._slider(name, settings)
            self.compensation = gui.add_dropdown(
                "compensation N", ("gravity", "full"), initial_value=settings.compensation, hint="N of Eq. (11)."
            )
            self._on_choice(self.compensation, "compensation")
            self.limit_avoidance = gui.add_dropdown(
                "limit avoidance",
                ("on", "off"),
                initial_value=settings.limit_avoidance,
                hint="The arm's position, speed and torque limits ranked above the obstacles (off: as the paper).",
            )
            self._on_choice(self.limit_avoidance, "limit_avoidance")
        with gui.add_folder("Task"):
            self.task = gui.add_dropdown("task", TASKS, initial_value=settings.task)
            self._on_choice(self.task, "task")
            self._slider("task_speed", settings)
        with gui.add_folder("Obstacles"):
            self.scene = gui.add_dropdown("preset scene", tuple(SCENES), initial_value=scene)
            load = gui.add_button("Load preset")
            load.on_click(lambda _: actions.load_scene(str(self.scene.value)))
            self.selected = gui.add_dropdown("selected obstacle", ("none",), initial_value="none")
            x, y, z, r = (OBSTACLE_SLIDERS[k] for k in ("x", "y", "z", "radius"))
            self.obs_x = gui.add_slider("obstacle x [m]", x.lo, x.hi, 0.005, x.default)
            self.obs_y = gui.add_slider("obstacle y [m]", y.lo, y.hi, 0.005, y.default)
            self.obs_z = gui.add_slider("obstacle z [m]", z.lo, z.hi, 0.005, 0.5)
            self.obs_r = gui.add_slider("obstacle radius [m]", r.lo, r.hi, 0.005, r.default, hint="0 = point obstacle")
            for h in (self.obs_x, self.obs_y, self.obs_z, self.obs_r):
                h.on_update(self._edit_obstacle)
            self.selected.on_update(lambda ev: self._select(ev))
            add = gui.add_button("Add obstacle", hint=f"Up to {MAX_GUI_OBSTACLES}.")
            add.on_click(lambda _: self._added(actions.add_obstacle()))
            remove = gui.add_button("Remove selected")
            remove.on_click(lambda _: self._remove_selected())
            self.show_capsules = gui.add_checkbox("show link capsules", False)
            self.influence = gui.add_slider(
                "influence distance [m]", 0.02, 1.0, 0.01, 0.3, hint="Pairs closer than this are drawn."
            )
        with gui.add_folder("Run"):
            self.paused = gui.add_checkbox("pause", False)
            self.paused.on_update(self._pause_clicked)
            gui.add_button("Step 10 ms").on_click(lambda _: actions.step())
            gui.add_button("Reset").on_click(lambda _: actions.reset())
            gui.add_button("Restore defaults").on_click(lambda _: actions.restore_defaults())
        with gui.add_folder("Export"):
            csv = gui.add_button("Download CSV of this run")
            csv.on_click(self._csv_clicked)
            self.record_s = gui.add_slider("recording length [s]", 1.0, 20.0, 1.0, 5.0)
            rec = gui.add_button("Record the scene")
            rec.on_click(self._record_clicked)
            self.export_note = gui.add_markdown("")
        with gui.add_folder("Plots"):
            self.plots = Plots(server)
        self.sync_obstacles(actions.obstacle_items())

    # ------------------------------------------------------------------ buttons
    def _pause_clicked(self, ev: viser.GuiEvent) -> None:
        if ev.client is not None:
            self.actions.pause(bool(self.paused.value))

    def _csv_clicked(self, ev: viser.GuiEvent) -> None:
        if ev.client is not None:
            self.actions.download_csv(ev.client)

    def _record_clicked(self, ev: viser.GuiEvent) -> None:
        if ev.client is not None:
            self.actions.record(float(self.record_s.value), ev.client)

    # ------------------------------------------------------------------ builders
    def _slider(self, name: str, settings: Settings) -> None:
        label, step, hint = SLIDERS[name]
        row = RANGES[name]
        lo, hi, unit = row.lo, row.hi, row.unit
        h = self.server.gui.add_slider(
            label, lo, hi, step, float(getattr(settings, name)), hint=f"{hint} Range [{lo:g}, {hi:g}] {unit}."
        )
        self.handles[name] = h

        @h.on_update
        def _(ev: viser.GuiEvent) -> None:
            if ev.client is None:
                return
            value, why = clamp_value(name, float(h.value))
            if why is not None:
                _set(h, value)  # show the clamped value in the slider and its number box
            err = self.actions.change(**{name: value})
            self.say(why or err)

    def _on_choice(self, handle: Any, name: str) -> None:
        self.handles[name] = handle

        @handle.on_update
        def _(ev: viser.GuiEvent) -> None:
            if ev.client is not None:
                self.say(self.actions.change(**{name: str(handle.value)}))

    def say(self, text: str | None) -> None:
        """Show (or clear) a one-line message under the status panel."""
        self.message.content = f"⚠ {text}" if text else ""
        self.message.visible = bool(text)

    # ------------------------------------------------------------------ obstacles
    def _uid_of(self, label: str) -> int | None:
        return int(label[1:]) if label.startswith("#") else None

    def _select(self, ev: viser.GuiEvent) -> None:
        uid = self._uid_of(str(self.selected.value))
        for u, ob in self.actions.obstacle_items():
            if u == uid:
                self._show_obstacle(ob)

    def _show_obstacle(self, ob: Obstacle) -> None:
        for h, v in zip((self.obs_x, self.obs_y, self.obs_z, self.obs_r), (*ob.centre, ob.radius), strict=True):
            _set(h, v)

    def _edit_obstacle(self, ev: viser.GuiEvent) -> None:
        if ev.client is None:
            return
        uid = self._uid_of(str(self.selected.value))
        if uid is None:
            self.say("select an obstacle first (or add one)")
            return
        centre = (float(self.obs_x.value), float(self.obs_y.value), float(self.obs_z.value))
        self.say(self.actions.edit_obstacle(uid, centre, float(self.obs_r.value)))

    def _added(self, uid: int | None) -> None:
        if uid is None:
            self.say(f"at most {MAX_GUI_OBSTACLES} obstacles")
            return
        self.sync_obstacles(self.actions.obstacle_items(), select=uid)

    def _remove_selected(self) -> None:
        uid = self._uid_of(str(self.selected.value))
        if uid is not None:
            self.actions.remove_obstacle(uid)
        self.sync_obstacles(self.actions.obstacle_items())

    def sync_obstacles(self, items: list[tuple[int, Obstacle]], select: int | None = None) -> None:
        """Refresh the obstacle dropdown (and the sliders if the selected one moved)."""
        labels = tuple(f"#{u}" for u, _ in items) or ("none",)
        current = self._uid_of(str(self.selected.value))
        if select is None:
            select = current if any(u == current for u, _ in items) else (items[0][0] if items else None)
        if tuple(self.selected.options) != labels:
            self.selected.options = labels
        _set(self.selected, f"#{select}" if select is not None else "none")
        for u, ob in items:
            if u == select:
                self._show_obstacle(ob)

    def obstacle_moved(self, uid: int, ob: Obstacle) -> None:
        if self._uid_of(str(self.selected.value)) == uid:
            self._show_obstacle(ob)

    # ------------------------------------------------------------------ sync
    def show_settings(self, s: Settings) -> None:
        """Put every control to the values of ``s`` (after restore defaults or a refusal)."""
        for name, h in self.handles.items():
            _set(h, getattr(s, name))

    def update_status(self, pub: Published, sessions: str | None = None) -> None:
        """Refresh the status panel from ``pub``; ``sessions``: the server's session list, if any."""
        st, m = pub.status, pub.main
        lines = [
            f"**t = {m.t:.2f} s** · {'paused' if st.paused else 'running'} · "
            + (
                f"real time ×{st.rtf:.2f}"
                if st.realtime
                else f"**slower than real time** ×{st.rtf:.2f} (dropped {st.dropped_s:.1f} s)"
            ),
            f"loop {st.loop_hz:.0f} Hz · step {st.step_us:.0f} µs · tip error {m.error * 1000:.2f} mm",
            f"min clearance {_mm(m.d)} · collisions {m.collisions}"
            + (f" · ghost ({pub.settings.compare}): {_mm(pub.ghost.d)}, {pub.ghost.collisions}" if pub.ghost else ""),
        ]
        if not math.isnan(pub.stats.max_tilt):
            lines.append(f"tool held level · largest tilt so far {math.degrees(pub.stats.max_tilt):.3f}°")
        flags = []
        if m.damping2 > 0:
            flags.append(
                f"near a singularity: pseudo-inverse damped (μ² = {m.damping2:.1e} m², σ_min = {m.sigma_min * 1000:.1f} mm)"
            )
        if m.torque_over_limit:
            flags.append("a torque exceeds its joint limit")
        if m.at_joint_limit:
            flags.append("a joint is at its position limit")
        if m.task_scale < 1.0:
            flags.append(f"the arm's limits scale the task down (×{m.task_scale:.2f}): tracking suffers")
        if m.self_collisions:
            flags.append(f"self-collisions so far: {m.self_collisions}")
        if m.qp_status != "off":  # the barrier QP: its rows in range, and whether it had to relax them
            lines.append(f"barrier QP · {m.qp_rows} barrier row(s) in range · {m.qp_status}")
            if m.qp_status == "slack":
                flags.append(f"no command meets every barrier within the limits: relaxed by {m.qp_slack:.3g} m/s²")
            elif m.qp_status == "failed":
                flags.append("the QP solver did not converge this step: the unfiltered command, clipped, was used")
        if pub.settings.limit_avoidance == "on":  # information, not a warning: the limits at work
            lines.append(
                f"limits on · {m.saturated_joints} joint(s) at the edge of their acceleration box"
                if m.saturated_joints
                else "limits on · every joint inside its box"
            )
        lines += [f"⚠ {f}" for f in flags]
        self.status.content = "  \n".join(lines)
        failed = st.failure is not None
        self.failure.content = f"**Simulation stopped:** {st.failure}. Reset to continue." if failed else ""
        self.failure.visible = failed
        self.failure_reset.visible = failed
        if self.paused.value != st.paused:
            _set(self.paused, st.paused)
        if sessions is not None and sessions != self.sessions.content:
            self.sessions.content = sessions
            self.sessions.visible = True


def _set(handle: Any, value: object) -> None:
    """Set a GUI value from the server side (fires callbacks with ``event.client`` None)."""
    handle.value = value


def _mm(d: FloatArray) -> str:
    return f"{float(d.min()) * 1000:.1f} mm" if d.size else "—"


_SCALES: dict[str, Any] = {"x": {"time": False}}
"""The x axis is simulated time in seconds, not a date."""


class Plots:
    """The four live uPlot charts."""

    def __init__(self, server: viser.ViserServer | viser.ClientHandle) -> None:
        gui = server.gui
        roles = [*(s.role for s in desc.LINK_SEGMENTS), SPOON]
        z = (np.zeros(2),)
        self.roles = roles
        dist_series: list[Any] = [{"label": "t [s]"}]
        dist_series += [
            {"label": f"{r} [mm]", "stroke": c, "width": 1.5} for r, c in zip(roles, LINK_COLOURS, strict=True)
        ]
        dist_series += [
            {"label": f"ghost {r} [mm]", "stroke": c, "width": 1, "dash": (4, 4), "show": False}
            for r, c in zip(roles, LINK_COLOURS, strict=True)
        ]
        self.distance = gui.add_uplot(
            z * (1 + 2 * len(roles)),
            tuple(dist_series),
            title="clearance to the nearest obstacle [mm]",
            aspect=1.6,
            scales=_SCALES,
        )
        pair = [
            {"label": "t [s]"},
            {"label": "main", "stroke": "#d62728", "width": 1.5},
            {"label": "ghost", "stroke": "#1f77b4", "width": 1, "dash": (4, 4), "show": False},
        ]
        self.error = gui.add_uplot(z * 3, tuple(pair), title="tracking error ||e|| [mm]", aspect=1.6, scales=_SCALES)
        self.e_n = gui.add_uplot(
            z * 3, tuple(pair), title="null-space error ||e_N|| [rad/s]", aspect=1.6, scales=_SCALES
        )
        tau_series: list[Any] = [{"label": "t [s]"}]
        tau_series += [{"label": f"τ{j + 1}", "stroke": c, "width": 1} for j, c in enumerate(JOINT_COLOURS)]
        tau_series += [{"label": "limit", "stroke": "#000000", "width": 1, "dash": (6, 3)}]
        self.torque = gui.add_uplot(
            z * (2 + len(JOINT_COLOURS)), tuple(tau_series), title="|torque| / limit [%]", aspect=1.6, scales=_SCALES
        )
        self._ghost_shown = False
        self._effort = np.array(desc.JOINT_EFFORT)

    def update(self, history: History, ghost: bool) -> None:
        """Send the last :data:`PLOT_WINDOW_S` of ``history``, min-max decimated, in float32."""
        rows = history.rows(int(PLOT_WINDOW_S * 100))
        if len(rows) < 2:
            return
        c = history.index
        nl, n = len(self.roles), len(rows)
        none = np.full(n, np.nan)  # a link the arm does not have (the spoon on the flange arm)

        def col(name: str, scale: float = 1.0) -> FloatArray:
            return rows[:, c[name]] * scale if name in c else none

        series = [col(f"clearance_{r}_m", 1000) for r in self.roles]
        series += [col(f"ghost_clearance_{r}_m", 1000) for r in self.roles]
        series += [col("error_m", 1000), col("ghost_error_m", 1000), col("e_N_rad_s"), col("ghost_e_N_rad_s")]
        series += [np.abs(col(f"tau_{j + 1}_Nm")) / self._effort[j] * 100 for j in range(len(self._effort))]
        t, ys = decimate_minmax(rows[:, c["t_s"]], np.array(series), PLOT_COLUMNS)
        k = 2 * nl
        send_plot(self.distance, (t, *ys[:k]))
        send_plot(self.error, (t, ys[k], ys[k + 1]))
        send_plot(self.e_n, (t, ys[k + 2], ys[k + 3]))
        send_plot(self.torque, (t, *ys[k + 4 :], np.full_like(t, 100.0)))
        if ghost != self._ghost_shown:
            self._ghost_shown = ghost
            self.distance.series = (
                *self.distance.series[: 1 + nl],
                *({**s, "show": ghost} for s in self.distance.series[1 + nl :]),
            )
            for h in (self.error, self.e_n):
                h.series = (*h.series[:2], {**h.series[2], "show": ghost})
