"""The study's summary: rates with Wilson intervals, clearance quantiles, paired tests, the claim.

Read from the runs table only (:mod:`app.study.store`). Scopes: each family, ``all`` (every
family pooled) -- both without the scenes flagged ``on_path`` -- and ``on_path`` (the flagged
scenes of every family, reported apart).

Per method and scope: runs, successes, ``clear`` (no collision or self-collision) and
``tracked`` (the error targets met) counts, each rate with its 95 % Wilson interval, the
failures by cause, and the quantiles of the minimum clearance. Paired comparisons on the same
scenes, for every pair of methods: McNemar's exact and mid-p tests on success, clear and
tracked, Holm-adjusted across the pairs of a scope (per outcome), and the bootstrap 95 %
interval of the mean difference of minimum clearance.

The claim tested, for each length scale of the escape velocity against the reciprocal
distance, on ``all``: "the escape velocity keeps links clear more often than the reciprocal
distance, at equal tracking" is **supported** when its clear rate is higher with a
Holm-adjusted exact p below :data:`ALPHA` and its tracked rate is not significantly lower;
**contradicted** when the reciprocal keeps links clear significantly more often; otherwise
**not shown**; "supported, but not at equal tracking" when the clear rate is better but the
tracking significantly worse.
"""

from __future__ import annotations

import math
from itertools import combinations
from typing import Any

import numpy as np
import pyarrow as pa

from app.study import stats

ALPHA = 0.05
"""Significance level of the paired tests (after Holm's correction)."""
OUTCOMES = ("success", "clear", "tracked")
"""The paired outcomes tested."""
CLAIM = "the escape velocity keeps links clear more often than the reciprocal distance, at equal tracking"
"""The claim tested, as named in the issue."""
BOOT_SEED = 20261213
"""Seed of the bootstrap resampling."""


def _cols(table: pa.Table) -> dict[str, np.ndarray]:
    return {name: np.asarray(table.column(name).to_pylist()) for name in table.column_names}


def _rate(k: int, n: int) -> dict[str, Any]:
    if n == 0:
        return {"k": 0, "rate": math.nan, "ci95": [math.nan, math.nan]}
    lo, hi = stats.wilson(k, n)
    return {"k": k, "rate": round(k / n, 4), "ci95": [round(lo, 4), round(hi, 4)]}


def _scopes(c: dict[str, np.ndarray], families: list[str]) -> dict[str, np.ndarray]:
    flagged = c["on_path"].astype(bool)
    out = {f: (c["family"] == f) & ~flagged for f in families}
    out["all"] = ~flagged
    out["on_path"] = flagged
    return out


def method_rows(c: dict[str, np.ndarray], mask: np.ndarray, method: str) -> dict[str, Any]:
    """The per-method figures of one scope (module docstring)."""
    m = mask & (c["method"] == method)
    n = int(m.sum())
    within = (
        (c["joint_limit_steps"][m] == 0) & (c["max_joint_speed_ratio"][m] <= 1.0) & (c["max_torque_ratio"][m] <= 1.0)
    )
    return {
        "runs": n,
        "success": _rate(int(c["success"][m].sum()), n),
        "clear": _rate(int(c["clear"][m].sum()), n),
        "tracked": _rate(int(c["tracked"][m].sum()), n),
        "failures": {
            "collision": int(c["collision"][m].sum()),
            "self_collision": int(c["self_collision"][m].sum()),
            "tracking": int((~c["tracked"][m].astype(bool)).sum()),
            "limits": int((~within).sum()),
            "diverged": int(c["diverged"][m].sum()),
        },
        "min_clearance_mm": {k: round(v, 2) for k, v in stats.quantiles(c["min_clearance_mm"][m]).items()},
        "time_below_safe_s_mean": round(float(np.mean(c["time_below_safe_s"][m])), 4) if n else math.nan,
        "max_tracking_error_mm_median": round(float(np.median(c["max_tracking_error_mm"][m])), 4) if n else math.nan,
    }


def _paired(c: dict[str, np.ndarray], mask: np.ndarray, a: str, b: str) -> tuple[dict[str, np.ndarray], ...]:
    """Rows of ``a`` and ``b`` on the scenes both ran, in the same scene order."""
    out = []
    keys = None
    for method in (a, b):
        m = mask & (c["method"] == method)
        order = {(f, int(i)): k for k, (f, i) in enumerate(zip(c["family"][m], c["index"][m], strict=True))}
        keys = set(order) if keys is None else keys & set(order)
        out.append(({name: col[m] for name, col in c.items()}, order))
    common = sorted(keys or ())
    return tuple({name: col[[order[k] for k in common]] for name, col in rows.items()} for rows, order in out)


def comparisons(c: dict[str, np.ndarray], mask: np.ndarray, methods: list[str]) -> list[dict[str, Any]]:
    """Every pair of methods on one scope: McNemar per outcome (Holm across pairs) and the clearance difference."""
    out = []
    for a, b in combinations(methods, 2):
        ra, rb = _paired(c, mask, a, b)
        entry: dict[str, Any] = {"a": a, "b": b, "scenes": len(ra["family"])}
        for outcome in OUTCOMES:
            xa, xb = ra[outcome].astype(bool), rb[outcome].astype(bool)
            a_only, b_only = int((xa & ~xb).sum()), int((xb & ~xa).sum())
            exact, mid = stats.mcnemar(a_only, b_only)
            entry[outcome] = {"a_only": a_only, "b_only": b_only, "exact_p": exact, "mid_p": mid}
        mean, lo, hi = stats.bootstrap_mean(ra["min_clearance_mm"] - rb["min_clearance_mm"], BOOT_SEED)
        entry["min_clearance_diff_mm"] = {"mean": round(mean, 3), "ci95": [round(lo, 3), round(hi, 3)]}
        out.append(entry)
    for outcome in OUTCOMES:
        adjusted = stats.holm([e[outcome]["exact_p"] for e in out]) if out else []
        for e, p in zip(out, adjusted, strict=True):
            e[outcome]["holm_p"] = p
    return out


def verdict(entry: dict[str, Any]) -> str:
    """The claim's verdict from a comparison whose ``a`` is the escape velocity and ``b`` the reciprocal."""
    clear, tracked = entry["clear"], entry["tracked"]
    better = clear["a_only"] > clear["b_only"] and clear["holm_p"] < ALPHA
    worse = clear["b_only"] > clear["a_only"] and clear["holm_p"] < ALPHA
    tracks_worse = tracked["b_only"] > tracked["a_only"] and tracked["holm_p"] < ALPHA
    if better and tracks_worse:
        return "supported, but not at equal tracking"
    if better:
        return "supported"
    if worse:
        return "contradicted"
    return "not shown"


def summarize(table: pa.Table, families: list[str], methods: list[str]) -> dict[str, Any]:
    """Everything of the module docstring, as a JSON-ready dict."""
    c = _cols(table)
    scopes = _scopes(c, families)
    first = c["method"] == methods[0]
    scenes = {
        f: {
            "scenes": int((first & (c["family"] == f)).sum()),
            "on_path": int((first & (c["family"] == f) & scopes["on_path"]).sum()),
        }
        for f in families
    }
    per_method = {s: {m: method_rows(c, mask, m) for m in methods} for s, mask in scopes.items()}
    paired = {s: comparisons(c, mask, methods) for s, mask in scopes.items()}
    claim: dict[str, Any] = {"claim": CLAIM, "scope": "all (on-path scenes apart)", "alpha": ALPHA, "tests": []}
    for e in paired["all"]:
        if {e["a"], e["b"]} & {"reciprocal"} and (e["a"].startswith("ev-") or e["b"].startswith("ev-")):
            ev = e["a"] if e["a"].startswith("ev-") else e["b"]
            oriented = e if e["a"] == ev else _swap(e)
            claim["tests"].append(
                {
                    "escape_velocity": ev,
                    "clear_rate": [
                        per_method["all"][ev]["clear"]["rate"],
                        per_method["all"]["reciprocal"]["clear"]["rate"],
                    ],
                    "tracked_rate": [
                        per_method["all"][ev]["tracked"]["rate"],
                        per_method["all"]["reciprocal"]["tracked"]["rate"],
                    ],
                    "clear": oriented["clear"],
                    "tracked": oriented["tracked"],
                    "min_clearance_diff_mm": oriented["min_clearance_diff_mm"],
                    "verdict": verdict(oriented),
                }
            )
    return {"scenes": scenes, "per_method": per_method, "paired": paired, "claim": claim}


def _swap(e: dict[str, Any]) -> dict[str, Any]:
    """A comparison with ``a`` and ``b`` exchanged."""
    out = {"a": e["b"], "b": e["a"], "scenes": e["scenes"]}
    for outcome in OUTCOMES:
        x = e[outcome]
        out[outcome] = {**x, "a_only": x["b_only"], "b_only": x["a_only"]}
    d = e["min_clearance_diff_mm"]
    out["min_clearance_diff_mm"] = {"mean": -d["mean"], "ci95": [-d["ci95"][1], -d["ci95"][0]]}
    return out
