"""How many seeds per arm a comparison needs: the power of the probability-of-improvement test.

Question answered for a pair of arms X (a baseline) and Y (e.g. ``vpi``): *if the observed
per-seed values were the truth*, with how many seeds per arm would the 95 % bootstrap CI of
P(X > Y) exclude 0.5 in at least 80 % of grids?

Method (a parametric-free resampling estimate, seeded, so the report stays a function of the run):

1. The truth: each arm's empirical distribution of its observed per-seed values.
2. For a candidate n, ``STUDIES`` simulated grids: n values per arm drawn with replacement.
3. In each simulated grid, the report's own test: P(X > Y) (Mann–Whitney U / n², ties count ½)
   with a 95 % percentile-bootstrap CI from ``BOOTSTRAP`` resamples of each arm; the grid
   "decides" when the CI lies entirely above or entirely below 0.5.
4. Power(n) = the share of grids that decide; the answer is the smallest n of ``LADDER`` with
   power ≥ 0.8 (found by bisection: power grows with n), or None when even the largest does not
   reach it (e.g. two arms with the same observed values never decide).

Vectorised: a resample of an arm is a vector of counts over the pooled distinct values
(bincount of resampled indices), and the U statistic of counts is a rank sum with mid-ranks, O(distinct values)
per resample, so a whole ladder stays cheap even at 50 seeds per arm.
"""

from __future__ import annotations

import numpy as np

LADDER = (3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 80, 100, 150, 200)
STUDIES = 200  # simulated grids per candidate n
BOOTSTRAP = 200  # bootstrap resamples per simulated grid's CI
TARGET_POWER = 0.8
CONFIDENCE = 0.95


def _poi_of_counts(cx: np.ndarray, cy: np.ndarray, n: int) -> np.ndarray:
    """P(X > Y) + ½ P(X = Y) of count vectors over sorted distinct values (last axis), n per arm."""
    c = cx + cy
    below = np.cumsum(c, axis=-1) - c
    midrank = below + (c + 1) / 2.0
    rank_sum = np.sum(cx * midrank, axis=-1)
    return (rank_sum - n * (n + 1) / 2.0) / float(n * n)


def _counts(indices: np.ndarray, k: int) -> np.ndarray:
    """Counts over the support (last axis, length ``k``) of each row of ``indices`` (…, n)."""
    rows = indices.reshape(-1, indices.shape[-1])
    flat = rows + k * np.arange(len(rows))[:, None]
    counts = np.bincount(flat.ravel(), minlength=len(rows) * k)
    return counts.reshape(*indices.shape[:-1], k).astype(np.float64)


def power_at(x: np.ndarray, y: np.ndarray, n: int, seed: int = 0,
             studies: int = STUDIES, bootstrap: int = BOOTSTRAP) -> float:
    """Share of simulated n-per-arm grids whose 95 % CI of P(X > Y) excludes 0.5."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    support = np.unique(np.concatenate([x, y]))
    px = np.searchsorted(support, x)
    py = np.searchsorted(support, y)
    truth_x = np.bincount(px, minlength=len(support)) / len(x)
    truth_y = np.bincount(py, minlength=len(support)) / len(y)
    rng = np.random.default_rng([seed, n])
    k = len(support)
    # a simulated grid: n draws of each arm's truth, as indices into the support
    gx = rng.choice(k, size=(studies, n), p=truth_x)
    gy = rng.choice(k, size=(studies, n), p=truth_y)
    bx = _counts(np.take_along_axis(gx[None], rng.integers(0, n, size=(bootstrap, studies, n)), axis=2), k)
    by = _counts(np.take_along_axis(gy[None], rng.integers(0, n, size=(bootstrap, studies, n)), axis=2), k)
    poi = _poi_of_counts(bx, by, n)
    alpha = (1.0 - CONFIDENCE) / 2.0
    low, high = np.quantile(poi, [alpha, 1.0 - alpha], axis=0)
    return float(np.mean((low > 0.5) | (high < 0.5)))


def seeds_needed(x: np.ndarray, y: np.ndarray, seed: int = 0, ladder: tuple[int, ...] = LADDER) -> int | None:
    """Smallest n of ``ladder`` with power ≥ ``TARGET_POWER`` (bisection), None if none reaches it;
    None too when an arm has no finite value."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if not len(x) or not len(y):
        return None
    lo, hi = 0, len(ladder) - 1
    if power_at(x, y, ladder[hi], seed) < TARGET_POWER:
        return None
    while lo < hi:
        mid = (lo + hi) // 2
        if power_at(x, y, ladder[mid], seed) >= TARGET_POWER:
            hi = mid
        else:
            lo = mid + 1
    return ladder[lo]


def needed_text(n: int | None, have: int) -> str:
    """"12 (have 10)" / "> 200" for a table cell; a trailing ✓ when the grid already has enough."""
    if n is None:
        return f"> {LADDER[-1]}"
    return f"{n} ✓" if n <= have else str(n)
