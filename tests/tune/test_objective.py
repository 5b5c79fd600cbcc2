"""The objective: metrics of an evaluation curve, intermediate values, pruning."""

from __future__ import annotations

import math

import optuna
import pytest
from optuna.trial import TrialState

from pgbaselines.run.config import experiment_from_document
from pgbaselines.tune import study as studies
from pgbaselines.tune.objective import metric_value
from pgbaselines.tune.plan import make_plan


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


def test_intermediate_values_step_through_every_evaluation_of_every_seed(tmp_path, tiny):
    tiny["tune"].update(trials=1, pruner="median")
    plan = make_plan(experiment_from_document(tiny))
    url = f"sqlite:///{tmp_path / 's.db'}"
    studies.load_studies(plan, studies.open_storage(url), create=True)
    studies.work(plan, url, tmp_path)
    (trial,) = optuna.load_study(study_name="tiny-tune/Pendulum-v1/vpi", storage=url).trials
    # 2 seeds × 2 evaluations (every iteration of 2): steps 0..3; the last is the objective itself
    assert sorted(trial.intermediate_values) == [0, 1, 2, 3]
    assert trial.intermediate_values[3] == pytest.approx(trial.value)
    assert trial.value == pytest.approx(sum(trial.user_attrs["seed_values"]) / 2)
    assert trial.user_attrs["env_steps"] == 2 * 2 * 64


def test_a_pruned_trial_counts_toward_the_budget_with_the_steps_it_used(tmp_path, tiny, monkeypatch):
    tiny["tune"].update(trials=2, pruner="median")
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
    assert all(t.user_attrs["env_steps"] == 64 for t in trials)  # one iteration of one seed
    assert studies.study_state(optuna.load_study(study_name="tiny-tune/Pendulum-v1/vpi", storage=url), 2).complete(2)
