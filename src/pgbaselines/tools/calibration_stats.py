"""The calibration's precision: 95 % intervals over seeds, and when two candidates can be told apart.

A candidate's figures are means over its control-arm seeds of each seed's final evaluation
(success, trap, collision and timeout rates over that evaluation's episodes). A seed's outcome is
nearly all-or-nothing, so the seed is the unit of resampling: every interval is a 95 % percentile
bootstrap over seeds (``BOOTSTRAP_REPS`` resamples of the seeds with replacement, a fixed
generator seed, so a report is a function of the run folder). The rule's distance
d = |success − target_success| + |trap − target_trap| gets its interval the same way, from the
same resamples as the rates.

Two candidates cannot be told apart when the 95 % interval of their difference in d (each
candidate's seeds resampled independently: different tasks, so a seed number pairs nothing)
contains 0; the difference in success rate is reported beside it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

BOOTSTRAP_REPS = 10_000
BOOTSTRAP_SEED = 0
RATES = ("success_rate", "trap_rate", "collision_rate", "timeout_rate")


def per_seed(results: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """Each rate's values (n_seeds,) from the trials' ``result.json`` documents, in seed order."""
    ordered = sorted(results, key=lambda r: int(r.get("seed", 0)))
    return {k: np.array([float(r.get(k, math.nan)) for r in ordered], dtype=np.float64) for k in RATES}


def _percentiles(samples: np.ndarray) -> tuple[float, float]:
    low, high = np.percentile(samples, [2.5, 97.5])
    return float(low), float(high)


def _resampled_distance(values: Mapping[str, np.ndarray], targets: tuple[float, float],
                        rng: np.random.Generator) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Resampled means of every rate (REPS,) and of d, from one set of resampled seed indices."""
    n = len(values["success_rate"])
    idx = rng.integers(0, n, size=(BOOTSTRAP_REPS, n))
    means = {k: v[idx].mean(axis=1) for k, v in values.items()}
    d = np.abs(means["success_rate"] - targets[0]) + np.abs(means["trap_rate"] - targets[1])
    return means, d


def distance(values: Mapping[str, np.ndarray], targets: tuple[float, float]) -> float:
    """The rule's d of the mean rates: |mean success − target success| + |mean trap − target trap|."""
    return float(abs(values["success_rate"].mean() - targets[0]) + abs(values["trap_rate"].mean() - targets[1]))


def intervals(values: Mapping[str, np.ndarray], targets: tuple[float, float]) -> dict[str, float]:
    """Mean and 95 % interval of every rate and of d: keys ``success_rate``, ``success_rate_lo``,
    ``success_rate_hi``, …, ``distance``, ``distance_lo``, ``distance_hi``; NaN rates (a result
    without that figure) make that rate's entries NaN."""
    means, d = _resampled_distance(values, targets, np.random.default_rng(BOOTSTRAP_SEED))
    out: dict[str, float] = {}
    for key, samples in (*means.items(), ("distance", d)):
        point = distance(values, targets) if key == "distance" else float(values[key].mean())
        low, high = _percentiles(samples) if math.isfinite(point) else (math.nan, math.nan)
        out.update({key: point, f"{key}_lo": low, f"{key}_hi": high})
    return out


def difference(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray],
               targets: tuple[float, float]) -> dict[str, Any]:
    """d(b) − d(a) and success(b) − success(a), each with its 95 % interval (the seeds of a and b
    resampled independently), and ``told_apart``: whether the interval of d's difference excludes 0."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means_a, d_a = _resampled_distance(a, targets, rng)
    means_b, d_b = _resampled_distance(b, targets, rng)
    d_low, d_high = _percentiles(d_b - d_a)
    s_low, s_high = _percentiles(means_b["success_rate"] - means_a["success_rate"])
    return {"d_diff": distance(b, targets) - distance(a, targets), "d_diff_lo": d_low, "d_diff_hi": d_high,
            "success_diff": float(b["success_rate"].mean() - a["success_rate"].mean()),
            "success_diff_lo": s_low, "success_diff_hi": s_high,
            "told_apart": not d_low <= 0.0 <= d_high}


__all__ = ["BOOTSTRAP_REPS", "RATES", "difference", "distance", "intervals", "per_seed"]
