"""The study's figures: success with Wilson intervals, clearance CDFs, paired clearance differences.

Drawn from the runs table and the summary alone (:mod:`app.study.report`), with matplotlib's
Agg backend (no display).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pyarrow as pa


def success_figure(summary: dict[str, Any], families: list[str], methods: list[str], path: Path) -> Path:
    """Success rate with its 95 % Wilson interval, per method (bars) and family (groups)."""
    scopes = [*families, "all"]
    fig, ax = plt.subplots(figsize=(9, 4))
    width = 0.8 / len(methods)
    for k, m in enumerate(methods):
        rates = [summary["per_method"][s][m]["success"]["rate"] for s in scopes]
        cis = np.array([summary["per_method"][s][m]["success"]["ci95"] for s in scopes])
        x = np.arange(len(scopes)) + (k - (len(methods) - 1) / 2) * width
        err = np.abs(np.vstack([np.array(rates) - cis[:, 0], cis[:, 1] - np.array(rates)]))
        ax.bar(x, rates, width, yerr=err, capsize=2, label=m)
    labels = [f"{s}\n(n = {summary['per_method'][s][methods[0]]['runs']})" for s in scopes]
    ax.set_xticks(np.arange(len(scopes)), labels)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95 % Wilson)")
    ax.legend(fontsize=7, ncol=4, loc="lower left")
    ax.set_title("Success per method and family (on-path scenes apart)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def clearance_cdf_figure(table: pa.Table, families: list[str], methods: list[str], path: Path) -> Path:
    """Empirical CDF of each run's minimum clearance, one panel per family."""
    c = {n: np.asarray(table.column(n).to_pylist()) for n in ("family", "method", "on_path", "min_clearance_mm")}
    fig, axes = plt.subplots(1, len(families), figsize=(4 * len(families), 3.6), squeeze=False)
    for ax, f in zip(axes[0], families, strict=True):
        for m in methods:
            sel = (c["family"] == f) & (c["method"] == m) & ~c["on_path"].astype(bool)
            x = np.sort(c["min_clearance_mm"][sel].astype(float))
            if x.size:
                ax.step(x, np.arange(1, x.size + 1) / x.size, where="post", label=m)
        ax.axvline(0.0, color="k", lw=0.8, ls="--")
        ax.set_title(f)
        ax.set_xlabel("minimum clearance [mm]")
    axes[0][0].set_ylabel("fraction of runs")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def paired_figure(summary: dict[str, Any], path: Path, scope: str = "all") -> Path:
    """Mean paired difference of minimum clearance (a - b) with its bootstrap 95 % interval, per pair."""
    pairs = summary["paired"][scope]
    fig, ax = plt.subplots(figsize=(7, 0.3 * len(pairs) + 1.2))
    y = np.arange(len(pairs))
    mean = np.array([p["min_clearance_diff_mm"]["mean"] for p in pairs], dtype=float)
    ci = np.array([p["min_clearance_diff_mm"]["ci95"] for p in pairs], dtype=float).reshape(-1, 2)
    ax.errorbar(mean, y, xerr=np.abs(np.vstack([mean - ci[:, 0], ci[:, 1] - mean])), fmt="o", capsize=3)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(y, [f"{p['a']} - {p['b']}" for p in pairs], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("mean difference of minimum clearance [mm] (bootstrap 95 %)")
    ax.set_title(f"Paired clearance differences ({scope}, same scenes)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_all(
    summary: dict[str, Any], table: pa.Table, families: list[str], methods: list[str], folder: Path
) -> list[Path]:
    """The three figures into ``folder``."""
    return [
        success_figure(summary, families, methods, folder / "success.png"),
        clearance_cdf_figure(table, families, methods, folder / "clearance_cdf.png"),
        paired_figure(summary, folder / "paired_clearance.png"),
    ]
