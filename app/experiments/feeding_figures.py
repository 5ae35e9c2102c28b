"""The feeding experiment's figure: clearance to the patient, tracking and orientation error over time.

Drawn from the result records only (:mod:`app.experiments.feeding` fills them): every run on the
same three time axes, one colour per run.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from app.experiments.results import RunResult

DPI = 100
"""Resolution of the saved figure [dots per inch]."""
FLOOR = 1e-3
"""Smallest value drawn on the logarithmic error axes (a run at rest has zero error)."""


def _label(r: RunResult) -> str:
    s = r.summary
    if s["method"] == "escape-velocity":
        if s["v_m"] == 0:
            return "no avoidance"
        return f"escape velocity, λ = {s['lambda']:g} m, v_m = {s['v_m']:.3g} m/s"
    if s.get("barrier"):
        return f"{s['method']}, d_safe = {s['barrier']['d_safe_m'] * 1000:g} mm"
    return f"{s['method']}, gain {s['gain']:.3g}"


def draw_feeding(results: Sequence[RunResult], out: Path) -> None:
    """``feeding_clearance_errors.png``: per run, the spoon's and the rest of the arm's least
    distance to the patient [mm], the bowl's tracking error [mm] and its normal's tilt [deg]."""
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(12, 9.5), sharex=True)
    colours = plt.get_cmap("tab10")
    for k, r in enumerate(results):
        t = r.series["t"]
        groups = list(r.summary["distance_mm"])
        d = r.series["distance_mm"][:, :, 0]
        spoon = groups.index("spoon")
        arm = np.delete(d, spoon, axis=1).min(axis=1)
        c = colours(k % 10)
        a1.plot(t, d[:, spoon], color=c, label=_label(r))
        a1.plot(t, arm, color=c, ls="--", lw=1.0)
        a2.semilogy(t, np.maximum(r.series["error_mm"], FLOOR), color=c)
        a3.semilogy(t, np.maximum(r.series["orientation_deg"], FLOOR), color=c)
    a1.axhline(0.0, color="k", lw=0.6)
    a1.set_ylabel("clearance to the patient [mm]")
    a1.set_title("solid: the spoon; dashed: the rest of the arm (nearest sphere of the patient)", fontsize=8)
    a1.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    a2.axhline(5.0, color="k", lw=0.8, ls=":")
    a2.set_ylabel("bowl tracking error [mm]")
    a2.set_title("dotted: the 5 mm target", fontsize=8)
    a3.axhline(2.0, color="k", lw=0.8, ls=":")
    a3.set_ylabel("bowl normal from vertical [deg]")
    a3.set_title("dotted: the 2 deg target", fontsize=8)
    a3.set_xlabel("time [s]")
    for ax in (a1, a2, a3):
        ax.grid(True, alpha=0.35)
    fig.suptitle("Feeding: bowl plate to mouth and back, level, head nodding and turning; every method", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "feeding_clearance_errors.png", dpi=DPI)
    plt.close(fig)
