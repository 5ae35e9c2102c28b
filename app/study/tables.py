"""The study's tables as Markdown (``tables.md`` of the study folder), read from its summary alone."""

from __future__ import annotations

import math
from typing import Any


def _pct(r: dict[str, Any], runs: int) -> str:
    if not runs or r["rate"] is None or (isinstance(r["rate"], float) and math.isnan(r["rate"])):
        return "-"
    lo, hi = r["ci95"]
    return f"{r['k']}/{runs} = {100 * r['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _p(x: float) -> str:
    return f"{x:.2g}" if x >= 1e-4 else f"{x:.1e}"


def markdown(summary: dict[str, Any], families: list[str], methods: list[str]) -> str:
    """Scenes, success per family, outcomes and clearance on ``all``, paired tests, the claim."""
    pm = summary["per_method"]
    out = ["| family | scenes | flagged on the tip's path |", "|---|---:|---:|"]
    out += [f"| {f} | {summary['scenes'][f]['scenes']} | {summary['scenes'][f]['on_path']} |" for f in families]
    scopes = [*families, "all", "on_path"]
    out += ["", "Success (runs, rate, 95 % Wilson interval); on-path scenes apart:", ""]
    out += ["| method | " + " | ".join(scopes) + " |", "|---|" + "---|" * len(scopes)]
    for m in methods:
        out.append(f"| {m} | " + " | ".join(_pct(pm[s][m]["success"], pm[s][m]["runs"]) for s in scopes) + " |")
    out += [
        "",
        "Outcomes on `all` (every family, on-path scenes apart): failures by cause (a run may have several):",
        "",
    ]
    out += [
        "| method | clear | tracked | collision | self-collision | tracking | limits | diverged |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for m in methods:
        r = pm["all"][m]
        f = r["failures"]
        out.append(
            f"| {m} | {_pct(r['clear'], r['runs'])} | {_pct(r['tracked'], r['runs'])} | {f['collision']} | "
            f"{f['self_collision']} | {f['tracking']} | {f['limits']} | {f['diverged']} |"
        )
    out += ["", "Minimum clearance over each run [mm], quantiles over the runs of `all`:", ""]
    out += [
        "| method | q05 | q25 | median | q75 | q95 | mean time below d_safe [s] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for m in methods:
        q = pm["all"][m]["min_clearance_mm"]
        out.append(
            f"| {m} | {q['q05']} | {q['q25']} | {q['q50']} | {q['q75']} | {q['q95']} | {pm['all'][m]['time_below_safe_s_mean']} |"
        )
    out += [
        "",
        "Paired on the same scenes (`all`): McNemar exact p, Holm-adjusted across the pairs; clearance a - b:",
        "",
    ]
    out += [
        "| a | b | success: a only / b only | Holm p | clear: a only / b only | Holm p | clearance a - b [mm] (95 % bootstrap) |",
        "|---|---|---|---:|---|---:|---|",
    ]
    for e in summary["paired"]["all"]:
        s, c, d = e["success"], e["clear"], e["min_clearance_diff_mm"]
        out.append(
            f"| {e['a']} | {e['b']} | {s['a_only']} / {s['b_only']} | {_p(s['holm_p'])} | {c['a_only']} / {c['b_only']} | "
            f"{_p(c['holm_p'])} | {d['mean']} [{d['ci95'][0]}, {d['ci95'][1]}] |"
        )
    claim = summary["claim"]
    out += ["", f'The claim, "{claim["claim"]}" ({claim["scope"]}, alpha = {claim["alpha"]}):', ""]
    out += [
        "| escape velocity | clear: EV vs reciprocal | EV only / reciprocal only | exact p (Holm) | mid-p | tracked: EV vs reciprocal | tracked p (Holm) | verdict |",
        "|---|---|---|---|---:|---|---|---|",
    ]
    for t in claim["tests"]:
        c, tr = t["clear"], t["tracked"]
        out.append(
            f"| {t['escape_velocity']} | {100 * t['clear_rate'][0]:.1f} % vs {100 * t['clear_rate'][1]:.1f} % | "
            f"{c['a_only']} / {c['b_only']} | {_p(c['exact_p'])} ({_p(c['holm_p'])}) | {_p(c['mid_p'])} | "
            f"{100 * t['tracked_rate'][0]:.1f} % vs {100 * t['tracked_rate'][1]:.1f} % | "
            f"{_p(tr['exact_p'])} ({_p(tr['holm_p'])}) | **{t['verdict']}** |"
        )
    return "\n".join(out) + "\n"
