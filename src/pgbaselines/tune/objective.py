"""The objective of a tuning trial: the mean over the K tuning seeds of one metric of a run.

A tuning trial trains the suite's own trials, one per tuning seed, with the trial's sampled
settings, through ``run``'s engine dispatch (``run.execute.train_unit``: the same models, the
same periodic evaluation into eval.csv), into
``RUN_DIR/trials/<env>/<baseline>/trial-<n>/seed-<s>/``: under ``engine = "vectorized"`` its
seeds as one vectorised cell, under ``"sb3"`` one after another. The metrics, all maximised, read the
evaluation curve (deterministic policy on held-out episodes):

- ``success_auc``: the area under the evaluation success-rate curve over env steps, divided by
  the steps it spans (the mean success rate, trapezoid-weighted; one evaluation: its rate);
- ``final_success_rate``: the last evaluation's success rate;
- ``return_auc`` / ``final_return``: the same for the evaluation return.

Pruning (``tune.pruner = "median"``): after each evaluation of a unit's seeds the trial reports
its running objective — the completed seeds' metric and the running seeds' metric so far,
averaged — at step ``unit index × evaluations per run + evaluation index`` (one unit on the
vectorised engine, one per seed on sb3), so every trial of a study has seen the same env steps
at step k, and Optuna's MedianPruner stops a trial below the median of the earlier trials at
that step (not before half of the first run, where one evaluation says little).
"""

from __future__ import annotations

import os
import platform
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.core.atomic_io import make_folder, remove_tree
from pgbaselines.run.config import TrialConfig
from pgbaselines.run.failures import split_outcome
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

        from pgbaselines.run.execute import train_unit  # torch loads in the worker

        spec = self.plan.spec
        self.current = trial.number
        values = {p.name: p.suggest(trial) for p in self.cell.params}
        trial.set_user_attr("host", platform.node())
        trial.set_user_attr("pid", os.getpid())
        per_run = evaluations_per_run(self.plan, self.cell)
        done: list[float] = []
        steps = 0
        started = time.perf_counter()
        for u, seeds in enumerate(tuning_units(self.cell, spec.seeds)):
            configs = [tuning_trial(self.cell, values, seed, spec.iterations) for seed in seeds]
            folders = [trial_folder(self.run_dir, self.cell, trial.number, seed) for seed in seeds]
            rows: list[list[dict[str, Any]]] = [[] for _ in seeds]

            def on_evaluation(i: int, row: dict[str, Any], u: int = u, seeds: tuple[int, ...] = seeds,
                              rows: list[list[dict[str, Any]]] = rows) -> None:
                rows[i].append(row)
                if any(len(r) != len(rows[i]) for r in rows):  # the unit's other seeds have yet to report
                    return
                running = (sum(done) + sum(metric_value(spec.metric, r) for r in rows)) / (len(done) + len(rows))
                trial.report(running, u * per_run + len(rows[i]) - 1)
                if spec.pruner != "none" and trial.should_prune():
                    raise optuna.TrialPruned(f"running {spec.metric} {running:.3f} at evaluation {len(rows[i])} of "
                                             f"seed(s) {', '.join(map(str, seeds))}")

            try:
                for folder, config in zip(folders, configs, strict=True):
                    _begin(folder, config, trial.number, values)
                results = train_unit(configs, folders, on_evaluation)
            except optuna.TrialPruned:
                trial.set_user_attr("seed_values", done)
                trial.set_user_attr("env_steps", steps + sum(int(r[-1]["timesteps"]) for r in rows if r))
                raise
            except KeyboardInterrupt:  # stopped, not failed: retried under a new number, so nothing to keep
                for folder in folders:
                    if folder.is_dir():
                        remove_tree(folder)
                raise
            except BaseException:
                for folder in folders:
                    if folder.is_dir():
                        atomic_write_text(folder / "error.txt", traceback.format_exc())
                raise
            errors = [line for _, line in map(split_outcome, results) if line is not None]
            if errors:  # a tuning trial is all its seeds: one seed's fault fails the trial
                raise RuntimeError("; ".join(errors))
            steps += sum(int(result["timesteps"]) for result in results)
            done.extend(metric_value(spec.metric, r) for r in rows)
        trial.set_user_attr("seed_values", done)
        trial.set_user_attr("env_steps", steps)
        trial.set_user_attr("seconds", time.perf_counter() - started)
        return float(np.mean(done))


def tuning_units(cell: StudyCell, seeds: Sequence[int]) -> list[tuple[int, ...]]:
    """How a tuning trial's seeds train (``run.execute.train_unit``): one vectorised cell of all
    of them under ``engine = "vectorized"``, one after another under ``"sb3"``."""
    if cell.base.engine == "vectorized":
        return [tuple(seeds)]
    return [(seed,) for seed in seeds]
