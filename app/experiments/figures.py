"""Figures of the paper's section 6, drawn with matplotlib (Agg) from experiment results.

One PNG per paper figure, in the paper's style: time on the horizontal axis, distances in
[mm], a legend naming each curve, a grid. Figure 14 (screenshots) has no counterpart here.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from app.experiments.results import RunResult

DPI = 100
"""Resolution of the saved figures [dots per inch]."""
ROLE_LABEL = {"base": "base column", "upper_arm": "link two (upper arm)", "forearm": "forearm", "tool": "tool"}
"""Legend names of the paper geometry's links; any other group (the fitted geometry's joint
housings, ``link_2``, ...) is named as it is."""


def roles(r: RunResult) -> list[str]:
    """The run's link groups, in the order of its ``distance_mm`` columns."""
    return list(r.summary["distance_mm"])


def upper(r: RunResult) -> int:
    """Column of link two (the upper arm) in the run's ``distance_mm`` series."""
    return roles(r).index("upper_arm")


plt.rcParams.update(
    {
        "font.size": 9,
        "axes.grid": True,
        "grid.alpha": 0.35,
        "axes.spines.top": False,
        "axes.spines.right": False,
        "legend.frameon": False,
        "lines.linewidth": 1.3,
    }
)


def _save(fig: plt.Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _title(r: RunResult) -> str:
    s = r.summary
    if s["method"] == "escape-velocity":
        return f"escape velocity, v_m = {s['v_m']:.3g} m/s, λ = {s['lambda']:g} m"
    if s.get("barrier"):
        b = s["barrier"]
        return f"control-barrier QP, d_safe = {b['d_safe_m'] * 1000:g} mm, k1 = {b['k1']:g}, k2 = {b['k2']:g}"
    return f"{s['method']}, gain {s['gain']:.3g} (same initial null-space speed)"


def planar_distances(ax: plt.Axes, r: RunResult) -> None:
    """do1 and do2 (link two to obstacles one and two) against time."""
    t = r.series["t"]
    d = r.series["distance_mm"][:, upper(r), :]
    ax.plot(t, d[:, 0], label="do1 (obstacle one)")
    ax.plot(t, d[:, 1], "--", label="do2 (obstacle two)")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [mm]")
    ax.set_title(_title(r), fontsize=8)
    ax.legend()


def draw_planar(results: Sequence[RunResult], out: Path) -> None:
    """Figs. 9 (new method) and 10 (reciprocal), and all four methods side by side."""
    by = {r.summary["method"]: r for r in results}
    for fig_no, method, name in ((9, "escape-velocity", "escape_velocity"), (10, "reciprocal", "reciprocal")):
        if method in by:
            fig, ax = plt.subplots(figsize=(5.5, 3.4))
            planar_distances(ax, by[method])
            fig.suptitle(f"Fig. {fig_no}: distance of link two to obstacles one and two", fontsize=9)
            _save(fig, out / f"fig{fig_no:02d}_{name}.png")
    fig, axes = plt.subplots(2, 2, figsize=(9, 5.6), sharex=True, sharey=True)
    for ax, r in zip(axes.flat, results, strict=False):
        planar_distances(ax, r)
    for ax in list(axes.flat)[len(results) :]:
        ax.set_visible(False)
    fig.suptitle("Section 6.1: link two to both obstacles, every method at equal initial null-space speed", fontsize=9)
    _save(fig, out / "fig09_10_all_methods.png")


def draw_benchmark(r: RunResult, out: Path, other: RunResult | None = None) -> None:
    """Figs. 11, 12, 13, 15 and the distance of every link to the obstacle.

    ``other``: the same run with the other compensation mode, drawn in Fig. 12 for comparison.
    """
    s = r.series
    t = s["t"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2))
    for i, name in enumerate("xyz"):
        a1.plot(t, s["x_d"][:, i], label=f"{name}_d")
    a1.set_xlabel("time [s]")
    a1.set_ylabel("desired position [m]")
    a1.legend()
    vel = np.gradient(s["x_d"], t, axis=0) if len(t) > 1 else np.zeros_like(s["x_d"])
    for i, name in enumerate("xyz"):
        a2.plot(t, vel[:, i], label=f"v{name}_d")
    a2.set_xlabel("time [s]")
    a2.set_ylabel("desired velocity [m/s]")
    a2.legend()
    fig.suptitle("Fig. 11: desired task-space trajectory (a) position, (b) velocity", fontsize=9)
    _save(fig, out / "fig11_desired_trajectory.png")

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    err = np.linalg.norm(s["x_d"] - s["x"], axis=1) * 1000.0
    ax.plot(t, err, label=f"||x_d - x||, N = {r.summary['compensation']}")
    if other is not None:
        so = other.series
        err_o = np.linalg.norm(so["x_d"] - so["x"], axis=1) * 1000.0
        ax.plot(so["t"], err_o, "--", label=f"||x_d - x||, N = {other.summary['compensation']}")
    ax.axhline(0.2, color="r", lw=0.8, ls=":", label="paper: 0.2 mm after 4 s")
    ax.axvline(4.0, color="grey", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tracking error [mm]")
    ax.set_title(_title(r), fontsize=8)
    ax.legend()
    fig.suptitle("Fig. 12: main-task error (measured end-effector)", fontsize=9)
    _save(fig, out / "fig12_tracking_error.png")

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for i in range(s["v"].shape[1]):
        ax.plot(t, s["v"][:, i], label=rf"$\dot q_{i + 1}$")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("joint velocity [rad/s]")
    ax.legend(ncol=4, fontsize=7)
    fig.suptitle("Fig. 13: joint velocities", fontsize=9)
    _save(fig, out / "fig13_joint_velocities.png")

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    ax.plot(t, s["e_N"])
    ax.set_xlabel("time [s]")
    ax.set_ylabel("||e_N|| [rad/s]")
    fig.suptitle("Fig. 15: norm of the null-space velocity tracking error", fontsize=9)
    _save(fig, out / "fig15_null_space_error.png")

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for k, role in enumerate(roles(r)):
        ax.plot(t, s["distance_mm"][:, k, 0], label=ROLE_LABEL.get(role, role))
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance to the obstacle [mm]")
    ax.legend()
    fig.suptitle("Section 6.2: every link's surface distance to the obstacle", fontsize=9)
    _save(fig, out / "benchmark_link_distances.png")


def draw_sweep_vm(results: Sequence[RunResult], out: Path) -> None:
    """Fig. 16: link two's distance to the obstacle for each v_m."""
    fig, ax = plt.subplots(figsize=(5.8, 3.6))
    for r in results:
        ax.plot(r.series["t"], r.series["distance_mm"][:, upper(r), 0], label=f"v_m = {r.summary['v_m']:g} m/s")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance of link two to the obstacle [mm]")
    ax.legend(fontsize=7)
    fig.suptitle("Fig. 16: distance between link two and the obstacle for different v_m", fontsize=9)
    _save(fig, out / "fig16_distance_vs_vm.png")


def draw_sweep_speed(results: Sequence[RunResult], out: Path) -> None:
    """Fig. 17: link two's distance against the measured tip x for each task speed."""
    fig, ax = plt.subplots(figsize=(5.8, 3.6))
    for r in results:
        ax.plot(r.series["x"][:, 0], r.series["distance_mm"][:, upper(r), 0], label=f"{r.summary['speed']:g} m/s")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.invert_xaxis()
    ax.set_xlabel("measured end-effector x [m] (motion in -x)")
    ax.set_ylabel("distance of link two to the obstacle [mm]")
    ax.legend(title="cruise speed")
    v_m = results[0].summary["v_m"] if results else float("nan")
    method = f"v_m = {v_m:g} m/s" if v_m is not None else _title(results[0])
    fig.suptitle(f"Fig. 17: link two to the obstacle for different task speeds, {method}", fontsize=9)
    _save(fig, out / "fig17_distance_vs_tip_x.png")


def draw_sweep_lambda(results: Sequence[RunResult], tables: dict[str, Any], out: Path) -> None:
    """The length-scale finding: 6.1 balance and the Fig. 16 threshold against lambda."""
    planar = [r for r in results if r.summary.get("part") == "planar"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    cmap = plt.get_cmap("viridis")
    for i, r in enumerate(planar):
        c = cmap(i / max(len(planar) - 1, 1))
        d = r.series["distance_mm"][:, upper(r), :]
        lam = r.summary["lambda"]
        a1.plot(r.series["t"], d[:, 0], color=c, label=f"λ = {lam:g} m")
        a1.plot(r.series["t"], d[:, 1], color=c, ls="--")
    a1.set_xlabel("time [s]")
    a1.set_ylabel("distance [mm] (solid do1, dashed do2)")
    a1.legend(fontsize=7, loc="center right")
    a1.set_title("6.1 at the initial null-space speed of λ = 1 m, v_m = 20 m/s", fontsize=8)
    bal = tables.get("planar_balance", [])
    lams = [b["lambda"] for b in bal if b["abs_diff_final_mm"] is not None]
    diffs = [b["abs_diff_final_mm"] for b in bal if b["abs_diff_final_mm"] is not None]
    a2.semilogx(lams, diffs, "o-")
    a2.set_xlabel("length scale λ [m]")
    a2.set_ylabel("final |do1 - do2| [mm]")
    a2.set_title("6.1: imbalance of link two between the obstacles at the end", fontsize=8)
    fig.suptitle("Length scale of Eq. (18), section 6.1", fontsize=9)
    _save(fig, out / "lambda_planar_balance.png")

    thr = tables.get("threshold", [])
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for i, row in enumerate(thr):
        c = cmap(i / max(len(thr) - 1, 1))
        pts = sorted((float(k), v) for k, v in row["min_distance_mm"].items())
        a1.semilogx([p[0] for p in pts], [p[1] for p in pts], "o-", color=c, label=f"λ = {row['lambda']:g} m")
    clearance = results[0].summary.get("clearance_mm") if results else None
    if clearance is not None:
        a1.axhline(clearance, color="r", ls=":", lw=0.8)
    a1.axhline(0.0, color="k", lw=0.6)
    a1.set_xlabel("escape speed at link two's initial clearance, v_ref [m/s]")
    a1.set_ylabel("min distance link two - obstacle [mm]")
    a1.legend(fontsize=7)
    a1.set_title("Fig. 16 scene: minimum clearance", fontsize=8)
    ok = [row for row in thr if row["critical_v_ref"] is not None]
    a2.loglog([r["lambda"] for r in ok], [r["critical_v_ref"] for r in ok], "o-", label="critical v_ref")
    a2.loglog([r["lambda"] for r in ok], [r["critical_v_m"] for r in ok], "s--", label="critical v_m")
    bound = [r for r in ok if r.get("at_grid_minimum")]
    if bound:
        a2.loglog(
            [r["lambda"] for r in bound],
            [r["critical_v_ref"] for r in bound],
            "v",
            color="k",
            ms=7,
            label="upper bound (smallest v_ref tried)",
        )
    a2.set_xlabel("length scale λ [m]")
    a2.set_ylabel("critical escape speed [m/s]")
    a2.legend()
    a2.set_title("smallest speed that keeps link two clear", fontsize=8)
    fig.suptitle("Length scale of Eq. (18), Fig. 16 threshold", fontsize=9)
    _save(fig, out / "lambda_fig16_threshold.png")


def draw_moving(results: Sequence[RunResult], out: Path) -> None:
    """The moving-obstacle figures: joint-1 torque around the 7 mm update, raw against smoothed
    against still, with each step's largest torque change; every link's clearance in the approach."""
    steps = [r for r in results if r.summary.get("part") == "step" and "t_detail" in r.series]
    if steps:
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
        styles = {"none": ("k", ":"), "raw": ("tab:red", "-"), "smoothed": ("tab:blue", "-")}
        for r in steps:
            feed = r.summary["feed"]
            c, ls = styles.get(feed, ("grey", "-"))
            t, tau = r.series["t_detail"], r.series["tau_detail"]
            after = r.summary.get("max_torque_step_after_update_Nm", float("nan"))
            label = f"{feed}: {after:.3g} N·m after the update ({r.summary['max_torque_step_Nm']:.3g} in the run)"
            a1.plot(t, tau[:, 0], color=c, ls=ls, label=label)
            if len(t) > 1:
                a2.semilogy(t[1:], np.abs(np.diff(tau, axis=0)).max(axis=1), color=c, ls=ls, label=feed)
        t_step = steps[0].summary["step_time_s"]
        for ax in (a1, a2):
            ax.axvline(t_step, color="grey", lw=0.6)
            ax.set_xlabel("time [s]")
            ax.legend(fontsize=7)
        a1.set_ylabel("joint 1 torque [N·m]")
        a1.set_title("joint 1 torque, 1 kHz", fontsize=8)
        a2.set_ylabel("largest one-step torque change, any joint [N·m]")
        a2.set_title("one-step torque change", fontsize=8)
        fig.suptitle(f"The 6.2 obstacle moved 7 mm along y in one update at t = {t_step:g} s", fontsize=9)
        _save(fig, out / "moving_step_torque.png")
    approach = [r for r in results if r.summary.get("part") == "approach"]
    if approach:
        ncol = 3
        nrow = (len(approach) + ncol - 1) // ncol
        fig, axes = plt.subplots(nrow, ncol, figsize=(11, 3.1 * nrow), sharex=True, sharey=True, squeeze=False)
        for ax, r in zip(axes.flat, approach, strict=False):
            t = r.series["t"]
            for k, role in enumerate(roles(r)):
                ax.plot(t, r.series["distance_mm"][:, k, 0], label=ROLE_LABEL.get(role, role))
            ax.axhline(0.0, color="k", lw=0.6)
            s = r.summary
            name = "no avoidance (v_m = 0)" if s["method"] == "escape-velocity" and s["v_m"] == 0 else _title(r)
            ax.set_title(f"{name}\nmin {s['min_clearance_mm']:.1f} mm", fontsize=8)
            ax.set_xlabel("time [s]")
            ax.set_ylabel("clearance [mm]")
        for ax in list(axes.flat)[len(approach) :]:
            ax.set_visible(False)
        axes.flat[0].legend(fontsize=7)
        fig.suptitle("An obstacle approaching the forearm at 0.2 m/s (tip held): every link's clearance", fontsize=9)
        _save(fig, out / "moving_approach_clearance.png")


def draw(name: str, results: Sequence[RunResult], tables: dict[str, Any], out: Path) -> None:
    """Every figure of one experiment into ``out``."""
    if not results:
        return
    if name == "planar-two-obstacles":
        draw_planar(results, out)
    elif name == "benchmark":
        draw_benchmark(results[0], out, results[1] if len(results) > 1 else None)
    elif name == "sweep-vm":
        draw_sweep_vm(results, out)
    elif name == "sweep-speed":
        draw_sweep_speed(results, out)
    elif name == "sweep-lambda":
        draw_sweep_lambda(results, tables, out)
    elif name == "moving-obstacle":
        draw_moving(results, out)
    elif name == "feeding":
        from app.experiments.feeding_figures import draw_feeding

        draw_feeding(results, out)
    elif name == "barrier-qp":
        from app.experiments.barrier_figures import draw_barrier

        draw_barrier(results, tables, out)
