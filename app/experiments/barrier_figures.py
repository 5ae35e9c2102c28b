"""The figures of ``barrier-qp``: per scene, the clearance and the tracking error over time of
the escape velocity and of the control-barrier QP together."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from app.experiments.results import RunResult

DPI = 100
"""Resolution of the saved figures [dots per inch]."""

COLOURS = {"escape-velocity": "tab:blue", "cbf-qp": "tab:red"}
TITLES = {
    "6.1": "Section 6.1: two obstacles, the tip held",
    "6.2": "Section 6.2: the line past the obstacle",
    "approach": "An obstacle driven at the forearm, the tip held",
    "feeding": "Feeding: the spoon to the patient's mouth",
    "conflict": "Conflict: a sphere crossing the tip's own path",
}


def draw_barrier(results: Sequence[RunResult], tables: dict[str, Any], out: Path) -> None:
    """``qp_<scene>.png`` for every scene: clearance (the nearest link-obstacle pair) and tip error."""
    d_safe = float(tables["qp_d_safe_mm"])
    by_scene: dict[str, list[RunResult]] = {}
    for r in results:
        by_scene.setdefault(str(r.summary["qp_scene"]), []).append(r)
    for scene, runs in by_scene.items():
        fig, (ax_d, ax_e) = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True)
        for ax in (ax_d, ax_e):
            ax.grid(alpha=0.35)
        for r in runs:
            s = r.series
            d = s["distance_mm"]
            clear = d.reshape(len(d), -1).min(axis=1)
            method = str(r.summary["method"])
            ax_d.plot(s["t"], clear, color=COLOURS.get(method), label=method, lw=1.2)
            ax_e.plot(s["t"], s["error_mm"], color=COLOURS.get(method), label=method, lw=1.2)
        ax_d.axhline(d_safe, color="k", ls="--", lw=0.8, label=f"d_safe = {d_safe:g} mm")
        ax_d.axhline(0.0, color="0.5", lw=0.6)
        ax_d.set_ylabel("clearance [mm]")
        low, high = ax_d.get_ylim()
        ax_d.set_ylim(min(-5.0, low), min(high, max(10.0 * d_safe, 300.0)))  # the band near d_safe readable
        ax_d.legend(fontsize=7, loc="best")
        ax_e.set_ylabel("tip error [mm]")
        ax_e.set_xlabel("t [s]")
        ax_e.set_yscale("symlog", linthresh=1.0)
        ax_e.set_ylim(bottom=0.0)
        fig.suptitle(TITLES.get(scene, scene), fontsize=9)
        fig.tight_layout()
        fig.savefig(out / f"qp_{scene}.png", dpi=DPI)
        plt.close(fig)
