"""Statistics of the report: point estimates and 95 % stratified-bootstrap intervals (rliable).

Why rliable: with the handful of seeds an RL benchmark can afford, a mean ± std says little;
rliable's stratified bootstrap (Agarwal et al., NeurIPS 2021) gives percentile confidence
intervals of the mean and of the interquartile mean (IQM, robust to one outlying seed), and the
probability of improvement P(X > Y) between two baselines.

Reproducibility: rliable's ``StratifiedBootstrap.update_indices`` draws its resampling indices
from numpy's *global* RNG (``np.random.choice``) and ignores the ``random_state`` it passes to
``arch``. Every interval is therefore computed inside ``seeded_global_rng(seed)``, which seeds
the global RNG right before the call and restores the caller's state afterwards, so a report is
a pure function of the run folder and the seed. Every call uses the same seed (common random
numbers), so an interval does not depend on which other intervals were computed before it.

Speed: the bootstrap calls the statistic once per replicate (50,000 for publication).
``scipy.stats.trim_mean`` and ``scipy.stats.mannwhitneyu`` spend most of a call on argument
handling, so the *resampled* statistics use numpy equivalents (``iqm_columns``,
``improvement_probability``) that reproduce rliable's values exactly (tested); the point
estimates are rliable's own functions.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from rliable import library as rly
from rliable import metrics as rly_metrics

PUBLICATION_REPS = 50_000
DEFAULT_SEED = 0
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its confidence interval (NaN everywhere when there is no data)."""

    value: float
    low: float
    high: float

    @staticmethod
    def missing() -> Estimate:
        return Estimate(float("nan"), float("nan"), float("nan"))

    def contains(self, x: float) -> bool:
        return bool(self.low <= x <= self.high)


@contextlib.contextmanager
def seeded_global_rng(seed: int) -> Iterator[None]:
    """Seed numpy's global RNG for the block (rliable samples from it) and restore it after."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(saved)


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean over all entries: rliable's ``aggregate_iqm`` (25 % trimmed mean)."""
    return float(rly_metrics.aggregate_iqm(np.asarray(scores, dtype=np.float64)))


def iqm_columns(scores: np.ndarray) -> np.ndarray:
    """25 % trimmed mean of each column, computed as ``scipy.stats.trim_mean`` does (same
    partition, same slice), without scipy's per-call overhead."""
    a = np.asarray(scores, dtype=np.float64)
    n = a.shape[0]
    low = int(0.25 * n)
    high = n - low
    if n == 0:
        return np.full(a.shape[1:], np.nan)
    part = np.partition(a, (low, high - 1), axis=0)
    return np.mean(part[low:high], axis=0)


def improvement_probability(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """P(X > Y) + ½ P(X = Y) averaged over tasks (columns): the Mann–Whitney U statistic over
    n_x·n_y, i.e. exactly rliable's ``probability_of_improvement``, in numpy."""
    x = np.asarray(scores_x, dtype=np.float64)
    y = np.asarray(scores_y, dtype=np.float64)
    greater = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(greater + 0.5 * ties))


def column_estimates(
    scores: np.ndarray, reps: int = PUBLICATION_REPS, seed: int = DEFAULT_SEED
) -> tuple[list[Estimate], list[Estimate]]:
    """Mean and IQM of each column of ``scores`` (runs × metrics) with 95 % percentile
    intervals from rliable's stratified bootstrap over runs, in one bootstrap (each column is
    resampled over runs, which is what a per-metric bootstrap would do).

    Returns ``(means, iqms)``, one ``Estimate`` per column. A column holding a NaN (a metric a
    trial did not record) gets ``Estimate.missing()``: dropping rows in one column only would
    make its interval come from fewer runs than the table says.
    """
    a = np.asarray(scores, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"scores must be runs × metrics, got shape {a.shape}")
    k = a.shape[1]
    if a.shape[0] == 0:
        return [Estimate.missing()] * k, [Estimate.missing()] * k
    finite = np.all(np.isfinite(a), axis=0)
    clean = np.where(finite[None, :], a, 0.0)

    def statistic(s: np.ndarray) -> np.ndarray:
        return np.concatenate([s.mean(axis=0), iqm_columns(s)])

    with seeded_global_rng(seed):
        _, intervals = rly.get_interval_estimates(
            {"scores": clean}, statistic, reps=reps, confidence_interval_size=CONFIDENCE
        )
    ci = intervals["scores"]
    means, iqms = [], []
    for j in range(k):
        if not finite[j]:
            means.append(Estimate.missing())
            iqms.append(Estimate.missing())
            continue
        col = clean[:, j]
        means.append(Estimate(float(np.mean(col)), float(ci[0, j]), float(ci[1, j])))
        iqms.append(Estimate(iqm(col), float(ci[0, k + j]), float(ci[1, k + j])))
    return means, iqms


def task_estimates(
    scores: np.ndarray, reps: int = PUBLICATION_REPS, seed: int = DEFAULT_SEED
) -> tuple[Estimate, Estimate]:
    """Mean and IQM over *all* entries of a runs × tasks matrix (e.g. success rate of every
    seed on every env) with rliable's bootstrap stratified over tasks: each task's runs are
    resampled separately, so a hard task is not traded against an easy one."""
    a = np.asarray(scores, dtype=np.float64)
    if a.size == 0 or not np.all(np.isfinite(a)):
        return Estimate.missing(), Estimate.missing()

    def statistic(s: np.ndarray) -> np.ndarray:
        return np.array([np.mean(s), _trim_all(s)])

    with seeded_global_rng(seed):
        _, intervals = rly.get_interval_estimates(
            {"scores": a}, statistic, reps=reps, confidence_interval_size=CONFIDENCE
        )
    ci = intervals["scores"]
    return (
        Estimate(float(np.mean(a)), float(ci[0, 0]), float(ci[1, 0])),
        Estimate(iqm(a), float(ci[0, 1]), float(ci[1, 1])),
    )


def _trim_all(s: np.ndarray) -> float:
    return float(iqm_columns(s.reshape(-1, 1))[0])


def probability_of_improvement(
    scores_x: np.ndarray, scores_y: np.ndarray, reps: int = PUBLICATION_REPS, seed: int = DEFAULT_SEED
) -> Estimate:
    """P(X > Y) of baseline X over baseline Y (runs × tasks each, runs may differ) with rliable's
    independent stratified bootstrap interval. The point estimate is rliable's function."""
    x = np.atleast_2d(np.asarray(scores_x, dtype=np.float64).T).T
    y = np.atleast_2d(np.asarray(scores_y, dtype=np.float64).T).T
    if x.shape[0] == 0 or y.shape[0] == 0 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        return Estimate.missing()
    point = float(rly_metrics.probability_of_improvement(x, y))
    with seeded_global_rng(seed):
        _, intervals = rly.get_interval_estimates(
            {"poi": [x, y]}, improvement_probability, reps=reps, confidence_interval_size=CONFIDENCE
        )
    ci = np.asarray(intervals["poi"]).ravel()
    return Estimate(point, float(ci[0]), float(ci[1]))
