"""The objective of a tuning trial: the mean over the K tuning seeds of one metric of a run.

A tuning trial runs the suite's own trial (``run_trial``: the same ``BaselinePPO``, the same
periodic evaluation into eval.csv) once per tuning seed, with the trial's sampled settings, into
``RUN_DIR/trials/<env>/<baseline>/trial-<n>/seed-<s>/``. The metrics, all maximised, read the
evaluation curve (deterministic policy on held-out episodes):

- ``success_auc``: the area under the evaluation success-rate curve over env steps, divided by
  the steps it spans (the mean success rate, trapezoid-weighted; one evaluation: its rate);
- ``final_success_rate``: the last evaluation's success rate;
- ``return_auc`` / ``final_return``: the same for the evaluation return.

Pruning (``tune.pruner = "median"``): after each evaluation the trial reports its running
objective — the completed seeds' metric and the current run's metric so far, averaged — at step
``seed index × evaluations per run + evaluation index``, so every trial's step k has seen the
same env steps, and Optuna's MedianPruner stops a trial below the median of the earlier trials
at that step (not before half of the first run, where one evaluation says little).
"""

from __future__ import annotations

import os
import platform
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.core.atomic_io import make_folder, remove_tree
from pgbaselines.run.config import TrialConfig
from pgbaselines.run.store import atomic_write_json, atomic_write_text, env_slug, expected_eval_rows, package_versions
from pgbaselines.tune.plan import StudyCell, TuningPlan, tuning_trial

TRIALS_DIR = "trials"


def metric_value(metric: str, rows: list[dict[str, Any]]) -> float:
    """A metric of an evaluation curve (eval.csv rows in order)."""
    column = "eval/success_rate" if "success" in metric else "eval/return"
    y = np.array([float(r[column]) for r in rows])
    if metric.startswith("final"):
        return float(y[-1])
    x = np.array([float(r["timesteps"]) for r in rows])
    if len(rows) == 1 or x[-1] == x[0]:
        return float(y.mean())
    return float(np.trapezoid(y, x) / (x[-1] - x[0]))


def evaluations_per_run(plan: TuningPlan, cell: StudyCell) -> int:
    return expected_eval_rows(plan.spec.iterations, cell.base.eval.every_iterations)


def trial_folder(run_dir: Path, cell: StudyCell, number: int, seed: int) -> Path:
    return run_dir / TRIALS_DIR / env_slug(cell.env_id) / cell.baseline / f"trial-{number:04d}" / f"seed-{seed}"


def _begin(folder: Path, config: TrialConfig, number: int, values: dict[str, Any]) -> None:
    """A fresh folder holding config.json, as the run store's trial folders do (a retried trial
    gets a new number, so a folder that exists is a leftover of a wiped study: replaced)."""
    if folder.exists():
        remove_tree(folder)
    make_folder(folder)
    atomic_write_json(folder / "config.json", {"digest": config.digest(), "trial": config.to_dict(),
                                               "packages": package_versions(),
                                               "tuning": {"trial": number, "params": values}})


class Objective:
    """Optuna's objective for one study."""

    def __init__(self, plan: TuningPlan, cell: StudyCell, run_dir: Path) -> None:
        self.plan, self.cell, self.run_dir = plan, cell, run_dir
        self.current: int | None = None  # the trial number running in this process, for Ctrl-C

    def __call__(self, trial: Any) -> float:
        import optuna

        from pgbaselines.run.trial import run_trial  # torch loads in the worker

        spec = self.plan.spec
        self.current = trial.number
        values = {p.name: p.suggest(trial) for p in self.cell.params}
        trial.set_user_attr("host", platform.node())
        trial.set_user_attr("pid", os.getpid())
        per_run = evaluations_per_run(self.plan, self.cell)
        done: list[float] = []
        steps = 0
        started = time.perf_counter()
        for k, seed in enumerate(spec.seeds):
            config = tuning_trial(self.cell, values, seed, spec.iterations)
            folder = trial_folder(self.run_dir, self.cell, trial.number, seed)
            rows: list[dict[str, Any]] = []

            def on_evaluation(row: dict[str, Any], k: int = k, seed: int = seed,
                              rows: list[dict[str, Any]] = rows) -> None:
                rows.append(row)
                running = (sum(done) + metric_value(spec.metric, rows)) / (len(done) + 1)
                trial.report(running, k * per_run + len(rows) - 1)
                if spec.pruner != "none" and trial.should_prune():
                    raise optuna.TrialPruned(f"running {spec.metric} {running:.3f} at evaluation {len(rows)} of "
                                             f"seed {seed}")

            try:
                _begin(folder, config, trial.number, values)
                result = run_trial(config, folder, on_evaluation)
            except optuna.TrialPruned:
                trial.set_user_attr("seed_values", done)
                trial.set_user_attr("env_steps", steps + int(rows[-1]["timesteps"]))
                raise
            except KeyboardInterrupt:  # stopped, not failed: retried under a new number, so nothing to keep
                if folder.is_dir():
                    remove_tree(folder)
                raise
            except BaseException:
                atomic_write_text(folder / "error.txt", traceback.format_exc())
                raise
            steps += int(result["timesteps"])
            done.append(metric_value(spec.metric, rows))
        trial.set_user_attr("seed_values", done)
        trial.set_user_attr("env_steps", steps)
        trial.set_user_attr("seconds", time.perf_counter() - started)
        return float(np.mean(done))
