"""Experiment files: validation, overrides, the grid."""

from __future__ import annotations

import pytest

from pgbaselines.baselines import NoConfig
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.config import (
    TrialConfig,
    apply_overrides,
    experiment_from_document,
    load_experiment,
    packaged_experiments,
)

DOC = {
    "name": "t",
    "envs": ["Pendulum-v1"],
    "baselines": ["vpi"],
    "seeds": [0, 1],
    "iterations": 2,
    "ppo": {"n_steps": 64, "batch_size": 32},
}


def test_grid_is_env_baseline_seed_with_shared_seeds():
    exp = experiment_from_document(DOC)
    trials = exp.trials()
    assert [(t.env_id, t.baseline, t.seed) for t in trials] == [("Pendulum-v1", "vpi", 0), ("Pendulum-v1", "vpi", 1)]
    assert trials[0].total_timesteps == 2 * 64
    assert trials[0].digest() != trials[1].digest()
    assert TrialConfig.from_dict(trials[0].to_dict()) == trials[0]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"nmae": "x"}, "unknown experiment key 'nmae'; valid keys: "),
        ({"ppo": {"n_step": 3}}, "unknown key 'ppo.n_step'; valid keys: "),
        ({"ppo": {"gamma": "high"}}, "ppo.gamma: expected a number"),
        ({"ppo": {"activation": "gelu"}}, "ppo.activation: 'gelu' is not valid; choose one of 'tanh', 'relu'"),
        ({"ppo": {"batch_size": 4096}}, "exceeds the rollout size"),
        ({"envs": ["NoSuchEnv-v9"]}, "unknown env id 'NoSuchEnv-v9'"),
        ({"baselines": ["nope"]}, "unknown baseline 'nope'; known baselines:"),
        ({"seeds": [1, 1]}, "seeds must be distinct"),
        ({"iterations": 0}, "iterations must be > 0"),
        ({"baseline": {"qq": {}}}, "names something not in this experiment"),
        ({"eval": {"episodes": "many"}}, "eval.episodes: expected an integer"),
    ],
)
def test_bad_input_names_the_key_and_the_valid_choices(change, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        experiment_from_document({**DOC, **change})


def test_set_overrides_use_toml_values_and_quoted_keys():
    doc = apply_overrides(DOC, ["ppo.n_steps=128", 'env."pgbaselines/CarNav-v1".timeout_penalty=-400', "seeds=[3]"])
    assert doc["ppo"]["n_steps"] == 128 and doc["seeds"] == [3]
    assert doc["env"]["pgbaselines/CarNav-v1"]["timeout_penalty"] == -400
    assert DOC["ppo"]["n_steps"] == 64  # the input is not modified
    with pytest.raises(ConfigError, match="expected key=value"):
        apply_overrides(DOC, ["ppo.n_steps"])


def test_packaged_experiments_validate():
    names = packaged_experiments()
    assert {"quick", "paper"} <= set(names)
    for name in names:
        exp = load_experiment(name)
        assert exp.trials()


def test_paper_experiment_has_the_paper_settings():
    exp = load_experiment("paper")
    ppo = exp.trials()[0].ppo
    assert (exp.iterations, ppo.n_steps, ppo.n_epochs, ppo.batch_size) == (300, 1024, 10, 64)
    assert (ppo.clip_range, ppo.learning_rate, ppo.gamma, ppo.gae_lambda) == (0.2, 3e-4, 0.998, 0.95)
    assert ppo.net_arch == (64, 64) and ppo.activation == "tanh"
    assert len(exp.seeds) == 50 and set(exp.baselines) == {"vpi", "oc", "stein", "qprop"}
    assert exp.engine == "vectorized" and not set(exp.seeds) & {0, 1, 2, 3, 4}  # no calibration seed


def test_missing_experiment_file_is_a_clear_error():
    with pytest.raises(ConfigError, match="neither a packaged experiment"):
        load_experiment("does/not/exist.toml")


def test_alias_runs_a_registered_baseline_under_another_name_and_config():
    doc = {**DOC, "baselines": ["vpi", "vpi-lam1"], "baseline": {"vpi-lam1": {"use": "vpi"}}}
    trials = experiment_from_document(doc).trials()
    alias = [t for t in trials if t.baseline == "vpi-lam1"]
    assert alias and alias[0].baseline_class == "vpi" and alias[0].baseline_config == NoConfig()
    assert alias[0].to_dict()["baseline_config"] == {"use": "vpi"}  # config.json keeps the alias
    plain = next(t for t in trials if t.baseline == "vpi")
    assert plain.baseline_class == "vpi" and plain.digest() != alias[0].digest()
    with pytest.raises(ConfigError, match=r"baseline.x.use: 'nope' is not a registered baseline"):
        experiment_from_document({**DOC, "baselines": ["x"], "baseline": {"x": {"use": "nope"}}})
    with pytest.raises(ConfigError, match=r"unknown key 'baseline.x.bogus'"):
        experiment_from_document({**DOC, "baselines": ["x"], "baseline": {"x": {"use": "vpi", "bogus": 1}}})


def test_trial_configs_are_resolved_so_the_digest_covers_defaults():
    from pgbaselines.envs import CarNavConfig
    from pgbaselines.run.config import experiment_from_document

    base = {"name": "r", "envs": ["pgbaselines/CarNav-v1"], "baselines": ["oc"], "seeds": [0]}
    plain = experiment_from_document(base).trials()[0]
    # every env and baseline key is in the trial, typed, defaults included
    assert isinstance(plain.env_config, CarNavConfig) and plain.env_config.timeout_penalty == -400.0
    assert plain.baseline_config.gae_lambda == 0.95 and plain.baseline_config.bootstrap == "oc"
    stored = plain.to_dict()
    assert stored["env_config"]["timeout_penalty"] == -400.0 and stored["baseline_config"]["gae_lambda"] == 0.95
    # the stored form parses back to the same typed trial (the one resolution runner, store and report share)
    back = TrialConfig.from_dict(stored)
    assert back == plain and back.digest() == plain.digest()
    # naming a default changes nothing; changing it changes the digest (a changed default reruns)
    same = experiment_from_document({**base, "env": {"pgbaselines/CarNav-v1": {"timeout_penalty": -400.0}},
                                     "baseline": {"oc": {"gae_lambda": 0.95}}}).trials()[0]
    assert same.digest() == plain.digest()
    other = experiment_from_document({**base, "env": {"pgbaselines/CarNav-v1": {"timeout_penalty": 0.0}}}).trials()[0]
    assert other.digest() != plain.digest()


@pytest.mark.parametrize(("section", "message"), [
    ({"env": {"pgbaselines/CarNav-v1": {"no_such_key": 1}}}, "unknown key 'env.pgbaselines/CarNav-v1.no_such_key'"),
    ({"baseline": {"oc": {"gae_lambda": 7.0}}}, "gae_lambda"),
])
def test_env_and_baseline_configs_fail_before_any_trial(section, message):
    from pgbaselines.run.config import experiment_from_document

    with pytest.raises(ConfigError, match=message):  # at load or expansion, before the runner starts
        experiment_from_document({"name": "r", "envs": ["pgbaselines/CarNav-v1"], "baselines": ["oc"],
                                  **section}).trials()
