"""The objective: metrics of an evaluation curve, intermediate values, pruning."""

from __future__ import annotations

import csv
import json
import math

import optuna
import pytest
from optuna.trial import TrialState

from pgbaselines.run.config import experiment_from_document
from pgbaselines.tune import study as studies
from pgbaselines.tune.objective import metric_value
from pgbaselines.tune.plan import make_plan


def csv_rows(path):
    with path.open() as fh:
        return [{k: v for k, v in row.items() if k != "time/wall_seconds"} for row in csv.DictReader(fh)]


def _rows(steps, success, returns):
    return [{"timesteps": t, "eval/success_rate": s, "eval/return": r} for t, s, r in zip(steps, success, returns,
                                                                                          strict=True)]


def test_metrics_of_an_evaluation_curve():
    rows = _rows([100, 200, 400], [0.0, 0.5, 1.0], [-400.0, 0.0, 1000.0])
    # trapezoids over env steps, divided by the span: (0.25 * 100 + 0.75 * 200) / 300
    assert metric_value("success_auc", rows) == pytest.approx(175 / 300)
    assert metric_value("final_success_rate", rows) == 1.0
    assert metric_value("return_auc", rows) == pytest.approx((-200 * 100 + 500 * 200) / 300)
    assert metric_value("final_return", rows) == 1000.0
    assert metric_value("success_auc", rows[:1]) == 0.0  # one evaluation: its value


@pytest.mark.parametrize("engine", ["sb3", "vectorized"])
def test_intermediate_values_step_through_every_evaluation_of_every_unit(tmp_path, tiny, engine):
    tiny["tune"].update(trials=1, pruner="median")
    tiny["engine"] = engine
    plan = make_plan(experiment_from_document(tiny))
    url = f"sqlite:///{tmp_path / 's.db'}"
    studies.load_studies(plan, studies.open_storage(url), create=True)
    studies.work(plan, url, tmp_path)
    (trial,) = optuna.load_study(study_name="tiny-tune/Pendulum-v1/vpi", storage=url).trials
    # sb3: 2 seeds one after the other × 2 evaluations (every iteration of 2): steps 0..3;
    # vectorized: both seeds in one cell, steps 0..1; the last is the objective itself
    last = 3 if engine == "sb3" else 1
    assert sorted(trial.intermediate_values) == list(range(last + 1))
    assert trial.intermediate_values[last] == pytest.approx(trial.value)
    assert trial.value == pytest.approx(sum(trial.user_attrs["seed_values"]) / 2)
    assert trial.user_attrs["env_steps"] == 2 * 2 * 64
    folder = tmp_path / "trials" / "Pendulum-v1" / "vpi" / "trial-0000"
    results = [json.loads((folder / f"seed-{s}" / "result.json").read_text()) for s in (1000, 1001)]
    configs = [json.loads((folder / f"seed-{s}" / "config.json").read_text()) for s in (1000, 1001)]
    assert all(c["trial"]["engine"] == engine for c in configs)
    # the engine the config names is the one that trained: a vectorised cell of both seeds
    assert [r.get("cell_seeds", 1) for r in results] == ([1, 1] if engine == "sb3" else [2, 2])


def test_a_tuning_trial_is_the_run_of_the_same_trial(tmp_path, tiny):
    """A vectorised tuning trial's seeds give the numbers `run` gives the same trials as one cell."""
    from pgbaselines.run.cell import run_cell
    from pgbaselines.tune.plan import tuning_trial

    tiny["tune"].update(trials=1)
    tiny["engine"], tiny["baselines"], tiny["baseline"] = "vectorized", ["vpi"], {}
    del tiny["tune"]["space"]["baseline"]
    plan = make_plan(experiment_from_document(tiny))
    url = f"sqlite:///{tmp_path / 's.db'}"
    studies.load_studies(plan, studies.open_storage(url), create=True)
    studies.work(plan, url, tmp_path / "tune")
    (trial,) = optuna.load_study(study_name="tiny-tune/Pendulum-v1/vpi", storage=url).trials
    configs = [tuning_trial(plan.cells[0], trial.params, s, 2) for s in (1000, 1001)]
    folders = [tmp_path / "run" / str(s) for s in (1000, 1001)]
    for f in folders:
        f.mkdir(parents=True)
    run_cell(configs, folders)
    tuned = tmp_path / "tune" / "trials" / "Pendulum-v1" / "vpi" / "trial-0000"
    for s, f in zip((1000, 1001), folders, strict=True):
        assert csv_rows(tuned / f"seed-{s}" / "eval.csv") == csv_rows(f / "eval.csv")


@pytest.mark.parametrize("engine", ["sb3", "vectorized"])
def test_a_pruned_trial_counts_toward_the_budget_with_the_steps_it_used(tmp_path, tiny, monkeypatch, engine):
    tiny["tune"].update(trials=2, pruner="median")
    tiny["engine"] = engine
    tiny["baselines"], tiny["baseline"] = ["vpi"], {}
    del tiny["tune"]["space"]["baseline"]
    # Optuna's ThresholdPruner with an unreachable bound stops every trial at its first evaluation
    monkeypatch.setattr(studies, "_pruner", lambda plan, cell: optuna.pruners.ThresholdPruner(lower=math.inf))
    plan = make_plan(experiment_from_document(tiny))
    url = f"sqlite:///{tmp_path / 's.db'}"
    studies.load_studies(plan, studies.open_storage(url), create=True)
    studies.work(plan, url, tmp_path)
    trials = optuna.load_study(study_name="tiny-tune/Pendulum-v1/vpi", storage=url).trials
    assert [t.state for t in trials] == [TrialState.PRUNED, TrialState.PRUNED]
    # one iteration of one seed (sb3), of both seeds of the cell (vectorized)
    assert all(t.user_attrs["env_steps"] == 64 * (1 if engine == "sb3" else 2) for t in trials)
    assert studies.study_state(optuna.load_study(study_name="tiny-tune/Pendulum-v1/vpi", storage=url), 2).complete(2)
