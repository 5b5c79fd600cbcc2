"""Per env × baseline statistics of the final policies (summary.csv and the report tables).

Every number is over the *complete* trials of a cell (one value per seed): the final
deterministic evaluation's outcome rates and return, and the final training return. Each gets
its mean and IQM with 95 % stratified-bootstrap intervals (``stats.column_estimates``); every
baseline also gets its probability of improvement over the reference baseline ``vpi`` (plain
PPO) on the final success rate and on the final return, with its interval, and the seeds per arm
at which that comparison would be decided with 80 % power (``pgbaselines.report.power``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pgbaselines.envs.outcomes import SUCCESS
from pgbaselines.report.load import RATE_COLUMNS, RunData
from pgbaselines.report.power import seeds_needed
from pgbaselines.report.stats import (
    PUBLICATION_REPS,
    Estimate,
    column_estimates,
    probability_of_improvement,
    task_estimates,
)

REFERENCE = "vpi"  # plain PPO: V^π as the baseline
SUMMARY_METRICS = (*RATE_COLUMNS, "final_return", "final_training_return")
POI_METRICS = {"success": SUCCESS.rate_column, "return": "final_return"}

SUMMARY_COLUMNS = [
    "env", "baseline", "n_trials", "n_planned",
    *[f"{m}_{s}" for m in SUMMARY_METRICS for s in ("mean", "ci_low", "ci_high", "iqm", "iqm_ci_low", "iqm_ci_high")],
    "n_reached_80pct", "median_steps_to_80pct",
    *[f"poi_{k}_vs_{REFERENCE}{s}" for k in POI_METRICS for s in ("", "_ci_low", "_ci_high", "_seeds_for_power")],
]


@dataclass
class CellSummary:
    """Statistics of one env × baseline cell."""

    env: str
    baseline: str
    n_trials: int
    n_planned: int
    mean: dict[str, Estimate] = field(default_factory=dict)
    iqm: dict[str, Estimate] = field(default_factory=dict)
    poi: dict[str, Estimate] = field(default_factory=dict)  # vs REFERENCE, keyed by POI_METRICS
    poi_seeds: dict[str, int | None] = field(default_factory=dict)  # seeds per arm for 80 % power (None: > ladder)
    n_reached: int = 0
    median_steps: float = math.nan
    values: dict[str, np.ndarray] = field(default_factory=dict)  # per-seed values, seed order

    def row(self) -> dict[str, Any]:
        out: dict[str, Any] = {"env": self.env, "baseline": self.baseline, "n_trials": self.n_trials,
                               "n_planned": self.n_planned}
        for m in SUMMARY_METRICS:
            mean, iqm = self.mean.get(m, Estimate.missing()), self.iqm.get(m, Estimate.missing())
            out.update({f"{m}_mean": mean.value, f"{m}_ci_low": mean.low, f"{m}_ci_high": mean.high,
                        f"{m}_iqm": iqm.value, f"{m}_iqm_ci_low": iqm.low, f"{m}_iqm_ci_high": iqm.high})
        out["n_reached_80pct"] = self.n_reached
        out["median_steps_to_80pct"] = self.median_steps
        for key in POI_METRICS:
            est = self.poi.get(key, Estimate.missing())
            needed = self.poi_seeds.get(key)
            out.update({f"poi_{key}_vs_{REFERENCE}": est.value, f"poi_{key}_vs_{REFERENCE}_ci_low": est.low,
                        f"poi_{key}_vs_{REFERENCE}_ci_high": est.high,
                        # inf: more than the power ladder's largest n; empty: no comparison
                        f"poi_{key}_vs_{REFERENCE}_seeds_for_power":
                            math.nan if key not in self.poi else (needed if needed is not None else math.inf)})
        return out


@dataclass
class Aggregate:
    """Success rate over all envs (tasks), for baselines with the same number of seeds on each."""

    baseline: str
    n_runs: int
    mean: Estimate
    iqm: Estimate


def summarize(run: RunData, trials: pd.DataFrame, reps: int = PUBLICATION_REPS, seed: int = 0) -> list[CellSummary]:
    """One ``CellSummary`` per planned env × baseline cell, grid order (empty cells included)."""
    cells = []
    for env, name, done, planned in run.cell_counts():
        rows = trials[(trials["env"] == env) & (trials["baseline"] == name)].sort_values("seed")
        cell = CellSummary(env, name, n_trials=done, n_planned=planned)
        if len(rows):
            matrix = rows[list(SUMMARY_METRICS)].to_numpy(dtype=np.float64)
            means, iqms = column_estimates(matrix, reps=reps, seed=seed)
            cell.mean = dict(zip(SUMMARY_METRICS, means, strict=True))
            cell.iqm = dict(zip(SUMMARY_METRICS, iqms, strict=True))
            cell.values = {m: matrix[:, j] for j, m in enumerate(SUMMARY_METRICS)}
            steps = rows["steps_to_80pct_success"].dropna()
            cell.n_reached = len(steps)
            cell.median_steps = float(steps.median()) if len(steps) else math.nan
        cells.append(cell)
    by_key = {(c.env, c.baseline): c for c in cells}
    for cell in cells:
        ref = by_key.get((cell.env, REFERENCE))
        if cell.baseline == REFERENCE or ref is None or not ref.values or not cell.values:
            continue
        for key, metric in POI_METRICS.items():
            cell.poi[key] = probability_of_improvement(cell.values[metric], ref.values[metric], reps=reps, seed=seed)
            cell.poi_seeds[key] = seeds_needed(cell.values[metric], ref.values[metric], seed=seed)
    return cells


def summary_frame(cells: list[CellSummary]) -> pd.DataFrame:
    return pd.DataFrame([c.row() for c in cells], columns=SUMMARY_COLUMNS)


def aggregate_success(
    run: RunData, trials: pd.DataFrame, reps: int = PUBLICATION_REPS, seed: int = 0
) -> list[Aggregate]:
    """Success rate across envs as rliable intends it: runs × tasks (envs), bootstrap stratified
    over envs. Only for runs with ≥ 2 envs, and only baselines with the same number of complete
    seeds on every env (the matrix must be rectangular)."""
    if len(run.envs) < 2:
        return []
    out = []
    for name in run.baselines:
        columns = []
        for env in run.envs:
            rows = trials[(trials["env"] == env) & (trials["baseline"] == name)].sort_values("seed")
            columns.append(rows[SUCCESS.rate_column].to_numpy(dtype=np.float64))
        lengths = {len(c) for c in columns}
        if len(lengths) != 1 or 0 in lengths:
            continue
        matrix = np.stack(columns, axis=1)
        mean, iqm = task_estimates(matrix, reps=reps, seed=seed)
        out.append(Aggregate(name, matrix.shape[0], mean, iqm))
    return out
