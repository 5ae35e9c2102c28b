"""Statistics of the study: Wilson intervals, McNemar's exact test, Holm's correction, the bootstrap.

Pure functions over counts and arrays (numpy and the standard library only):

* :func:`wilson` -- the Wilson score interval of a binomial proportion k / n (Wilson 1927):
  the p with ``(k/n - p)^2 = z^2 p (1 - p) / n``;
* :func:`mcnemar` -- McNemar's test on paired successes: with ``b`` pairs where only the first
  succeeds and ``c`` where only the second does, under the null ``b ~ Bin(b + c, 1/2)``; the
  exact two-sided p is ``min(1, 2 P(X <= min(b, c)))`` and the mid-p value subtracts
  ``P(X = min(b, c))`` once (Fagerland, Lydersen and Laake 2013);
* :func:`holm` -- Holm's step-down adjustment of m p-values (Holm 1979):
  ``p_(i) -> max_{j <= i} min(1, (m - j + 1) p_(j))`` in ascending order;
* :func:`bootstrap_mean` -- the percentile bootstrap interval of a mean (of paired differences),
  from a seeded generator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from robot.errors import InvalidParameter

Z95 = 1.959963984540054
"""The standard normal's 97.5 % quantile: two-sided 95 %."""


def _count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < 0:
        raise InvalidParameter(f"{name} must be an integer >= 0, got {value!r}")
    return int(value)


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` of the proportion ``k / n``.

    Raises:
        InvalidParameter: ``n`` < 1, ``k`` outside [0, n] or ``z`` not positive.
    """
    k, n = _count("k", k), _count("n", n)
    if n < 1 or k > n or not z > 0:
        raise InvalidParameter(f"wilson needs 0 <= k <= n, n >= 1 and z > 0, got k={k}, n={n}, z={z}")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def _binom_pmf(k: int, n: int) -> float:
    return math.comb(n, k) / 2.0**n


def mcnemar(b: int, c: int) -> tuple[float, float]:
    """McNemar's exact and mid-p two-sided p-values for ``b`` and ``c`` discordant pairs.

    Returns:
        ``(exact, mid_p)``; both 1 when there is no discordant pair.
    """
    b, c = _count("b", b), _count("c", c)
    n = b + c
    if n == 0:
        return 1.0, 1.0
    k = min(b, c)
    tail = sum(_binom_pmf(i, n) for i in range(k + 1))
    exact = min(1.0, 2.0 * tail)
    mid = min(1.0, 2.0 * (tail - 0.5 * _binom_pmf(k, n)))
    return exact, mid


def holm(p: Sequence[float]) -> list[float]:
    """Holm-adjusted p-values, in the order given.

    Raises:
        InvalidParameter: a p-value outside [0, 1] (NaN included).
    """
    ps = [float(x) for x in p]
    if not all(0.0 <= x <= 1.0 for x in ps):
        raise InvalidParameter(f"p-values must be in [0, 1], got {ps}")
    m = len(ps)
    order = sorted(range(m), key=lambda i: ps[i])
    out = [0.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * ps[i]))
        out[i] = running
    return out


def bootstrap_mean(x: npt.ArrayLike, seed: int, n_boot: int = 2000, level: float = 0.95) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the mean of ``x`` and its percentile bootstrap interval.

    Args:
        x: Values (paired differences), NaNs dropped.
        seed: Seed of the resampling generator.
        n_boot: Resamples.
        level: Coverage of the interval.

    Raises:
        InvalidParameter: ``n_boot`` < 1 or ``level`` not in (0, 1).
    """
    if n_boot < 1 or not 0.0 < level < 1.0:
        raise InvalidParameter(f"n_boot must be >= 1 and level in (0, 1), got {n_boot}, {level}")
    a = np.asarray(x, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = a[rng.integers(0, a.size, size=(n_boot, a.size))].mean(axis=1)
    tail = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [tail, 1.0 - tail])
    return float(a.mean()), float(lo), float(hi)


QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
"""Quantiles of the clearance reported per method."""


def quantiles(x: npt.ArrayLike) -> dict[str, float]:
    """The :data:`QUANTILES` of ``x`` (NaNs dropped), keyed ``q05`` ... ``q95``."""
    a = np.asarray(x, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {f"q{round(q * 100):02d}": math.nan for q in QUANTILES}
    return {f"q{round(q * 100):02d}": float(v) for q, v in zip(QUANTILES, np.quantile(a, QUANTILES), strict=True)}
