"""The [tune] table and the plan: the space, the seeds, budget parity — all checked before any write."""

from __future__ import annotations

import pytest

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.config import experiment_from_document
from pgbaselines.tune.plan import make_plan, tuning_trial


def _plan(doc, trials=None):
    return make_plan(experiment_from_document(doc), trials)


def test_one_study_per_cell_with_the_shared_and_own_keys(tiny):
    plan = _plan(tiny)
    assert [(c.env_id, c.baseline, c.study_name) for c in plan.cells] == [
        ("Pendulum-v1", "vpi", "tiny-tune/Pendulum-v1/vpi"), ("Pendulum-v1", "stein", "tiny-tune/Pendulum-v1/stein")]
    vpi, stein = plan.cells
    assert [p.name for p in vpi.params] == ["ppo.learning_rate"]
    assert [p.name for p in stein.params] == ["ppo.learning_rate", "baseline.phi_lr"]
    # the defaults lie in the space, so each study starts from them
    assert stein.default_values() == {"ppo.learning_rate": 3e-4, "baseline.phi_lr": 5e-4}
    trial = tuning_trial(stein, {"ppo.learning_rate": 2e-4, "baseline.phi_lr": 1e-3}, 1000, 2)
    assert (trial.seed, trial.iterations, trial.ppo.learning_rate, trial.baseline_config.phi_lr) == (
        1000, 2, 2e-4, 1e-3)
    assert trial.baseline_config.phi_steps == 2 and trial.save_model is False  # the cell's own keys stay
    assert plan.spec.startup_trials == 1 and plan.spec.eval_seeds == (0, 1)


def test_budget_parity_is_printed_per_env(tiny):
    (line,) = _plan(tiny, trials=5).parity_lines()
    assert line == ("budget parity on Pendulum-v1: vpi, stein each get 5 trials × 2 seeds × 2 iterations × "
                    "64 env steps = 1,280 env steps")


def test_a_budget_that_differs_between_baselines_is_refused(tiny):
    tiny["baseline"]["stein"]["ppo"] = {"n_steps": 128}  # stein alone would see twice the env steps
    with pytest.raises(ConfigError, match=r"budget differs between baselines on Pendulum-v1: vpi gets 3 trials × "
                                          r"2 seeds × 2 iterations × 64 env steps = 768 env steps; stein gets .* "
                                          r"= 1,536 env steps; every baseline must get the same ppo.n_steps"):
        _plan(tiny)


def _space(tiny, ppo=None, own=None):
    tiny["tune"]["space"] = {"ppo": ppo or {}, **({"baseline": own} if own else {})}
    return tiny


@pytest.mark.parametrize(("change", "message"), [
    (lambda t: _space(t, {"learnin_rate": {"low": 1e-4, "high": 1e-3}}),
     "unknown key 'tune.space.ppo.learnin_rate'; tunable PPO keys: batch_size"),
    (lambda t: _space(t, {"n_steps": {"low": 64, "high": 128}}), "tune.space.ppo.n_steps cannot be tuned"),
    (lambda t: _space(t, {"learning_rate": {"low": 1e-3, "high": 1e-4}}),
     r"tune.space.ppo.learning_rate: empty range: low \(0.001\) must be below high \(0.0001\)"),
    (lambda t: _space(t, {"learning_rate": {"low": 1e-3, "high": 1e-3}}), "empty range"),
    (lambda t: _space(t, {"ent_coef": {"low": 0.0, "high": 0.1, "log": True}}), "a log range needs low > 0"),
    (lambda t: _space(t, {"n_epochs": {"low": 1.5, "high": 4}}), "n_epochs is an integer key"),
    (lambda t: _space(t, {"learning_rate": {"choices": []}}), "choices must be a non-empty list"),
    (lambda t: _space(t, {"learning_rate": {"low": 1e-4, "hi": 1e-3}}), "unknown key 'hi'; give low, high"),
    (lambda t: _space(t, {"learning_rate": 1e-4}), "must be a table such as"),
    (lambda t: _space(t, {"activation": {"low": 0, "high": 1}}), "activation is not a number; give choices"),
    (lambda t: _space(t, {"clip_range": {"low": -0.1, "high": 0.3}}),
     r"tune.space.ppo.clip_range: -0.1 is not a valid setting for vpi on Pendulum-v1 \(ppo.clip_range must be > 0"),
    (lambda t: _space(t, {"learning_rate": {"low": 1e-4, "high": 1e-3}}, {"stein": {"phi_lrr": {"low": 0, "high": 1}}}),
     "unknown key 'tune.space.baseline.stein.phi_lrr'; keys of 'stein': objective"),
    (lambda t: _space(t, {"learning_rate": {"low": 1e-4, "high": 1e-3}}, {"oc": {"gae_lambda": {"low": 0, "high": 1}}}),
     "names a baseline not in this experiment"),
    (lambda t: _space(t, None, {"stein": {"phi_lr": {"low": 1e-4, "high": 1e-3}}}),
     "tune.space gives 'vpi' nothing to tune"),
    (lambda t: {**t, "tune": {**t["tune"], "trails": 3}}, "unknown key 'tune.trails'; valid keys: trials"),
    (lambda t: {**t, "tune": {**t["tune"], "metric": "auc"}}, "tune.metric: 'auc' is not valid; choose one of"),
    (lambda t: {**t, "tune": {**t["tune"], "pruner": "hyperband"}}, "tune.pruner: 'hyperband' is not valid"),
    (lambda t: {**t, "tune": {**t["tune"], "trials": 0}}, "tune.trials must be an integer in \\[1, 100,000\\]"),
    (lambda t: {**t, "tune": {**t["tune"], "seeds": [1]}}, "tune.seeds: 1 is also an evaluation seed"),
    (lambda t: {**t, "tune": {**t["tune"], "seeds": [2]}}, "tuning seed 2 and evaluation seed 1 share env seeds"),
    (lambda t: {**t, "tune": {**t["tune"], "seeds": []}}, "tune.seeds must be a non-empty list"),
    (lambda t: {k: v for k, v in t.items() if k != "tune"}, "has no \\[tune\\] table"),
])
def test_bad_tuning_input_names_what_is_wrong_and_what_is_valid(tiny, change, message):
    with pytest.raises(ConfigError, match=message):
        _plan(change(tiny))


def test_trials_flag_overrides_the_table_and_is_checked(tiny):
    assert _plan(tiny, trials=7).spec.trials == 7
    with pytest.raises(ConfigError, match="--trials must be an integer in \\[1, 100,000\\]"):
        _plan(tiny, trials=0)


def test_packaged_tuning_experiments_plan_with_parity():
    from pgbaselines.run.config import load_experiment

    for name, per_study in (("tune-quick", 6 * 2 * 12 * 256), ("tune-paper", 24 * 3 * 300 * 1024)):
        plan = make_plan(load_experiment(name))
        assert len(plan.cells) == 8
        assert {plan.budget(c).total for c in plan.cells} == {per_study}
        assert not set(plan.spec.seeds) & set(plan.experiment.seeds)
