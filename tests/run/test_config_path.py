"""A config value takes one typed path from the experiment file to the code that uses it: a field
added to a config arrives there without anyone copying it by hand, or fails loudly."""

from __future__ import annotations

import dataclasses

import pytest
import torch as th

from pgbaselines.core.config_tools import ConfigError, doc_field
from pgbaselines.engine.update import UpdateSettings
from pgbaselines.harness.obs_norm import NormalizedObservations
from pgbaselines.run import config as run_config
from pgbaselines.run.config import Experiment, experiment_from_document
from pgbaselines.run.trial import build_model, model_kwargs, policy_kwargs_of
from pgbaselines.run.trial_config import ENV, HARNESS, POLICY, SB3, EvalConfig, PPOConfig, TrialConfig

SMALL = {"n_steps": 16, "batch_size": 8, "n_epochs": 1}


def _trial(ppo: PPOConfig) -> TrialConfig:
    return TrialConfig(experiment="t", env_id="Pendulum-v1", baseline="vpi", seed=0, iterations=1, ppo=ppo,
                       eval=EvalConfig())


def _extended_ppo(name: str, annotation: object, default: object, **metadata: object) -> type:
    """PPOConfig with one more field, as a contributor would add it."""
    return dataclasses.make_dataclass(
        "PPOConfig", [(name, annotation, doc_field(default, f"a new key {name}", **metadata))],
        bases=(PPOConfig,), frozen=True)


def test_every_ppo_field_names_its_destination():
    destinations = {f.name: f.metadata.get("to") for f in dataclasses.fields(PPOConfig)}
    assert {name for name, to in destinations.items() if to not in (SB3, POLICY, ENV, HARNESS)} == set()


def test_a_new_sb3_key_reaches_the_model():
    # SB3's value-function clip, absent from PPOConfig: declared with to=SB3, it arrives unasked
    extended = _extended_ppo("clip_range_vf", float, 0.3, to=SB3)
    model = build_model(_trial(extended(**SMALL)))
    assert model.clip_range_vf(1.0) == pytest.approx(0.3)
    assert build_model(_trial(PPOConfig(**SMALL))).clip_range_vf is None


def test_a_new_harness_key_reaches_the_model(monkeypatch: pytest.MonkeyPatch):
    from pgbaselines.harness.ppo import BaselinePPO

    seen = {}
    init = BaselinePPO.__init__

    def spy(self, *args, probe: int = -1, **kwargs):  # a BaselinePPO keyword of the harness
        seen["probe"] = probe
        init(self, *args, **kwargs)

    monkeypatch.setattr(BaselinePPO, "__init__", spy)
    build_model(_trial(_extended_ppo("probe", int, 7, to=HARNESS)(**SMALL)))
    assert seen == {"probe": 7}


def test_a_key_of_no_destination_fails_instead_of_vanishing():
    with pytest.raises(TypeError, match=r"PPOConfig\.forgotten names no destination"):
        model_kwargs(_extended_ppo("forgotten", int, 1)(**SMALL))


# each POLICY field with another value: policy_kwargs_of must show the change (a new POLICY field
# fails the first assertion until it is handled there and listed here)
POLICY_CHANGES = {"net_arch": (32,), "activation": "relu", "log_std_init": -1.0, "normalize_observations": False,
                  "obs_clip": 3.0}


def test_policy_kwargs_read_every_policy_field():
    policy_fields = {f.name for f in dataclasses.fields(PPOConfig) if f.metadata.get("to") == POLICY}
    assert policy_fields == set(POLICY_CHANGES)
    base = PPOConfig(normalize_observations=True)  # so that obs_clip is read
    for name, value in POLICY_CHANGES.items():
        assert policy_kwargs_of(dataclasses.replace(base, **{name: value})) != policy_kwargs_of(base), name
    kwargs = policy_kwargs_of(base)
    assert kwargs["activation_fn"] is th.nn.Tanh and kwargs["features_extractor_class"] is NormalizedObservations


def test_the_engine_update_takes_its_settings_from_the_ppo_config():
    ppo = PPOConfig(n_epochs=3, batch_size=32, clip_range=0.1, ent_coef=0.01, target_kl=0.05,
                    measure_pg_variance=False)
    settings = UpdateSettings.of(ppo)
    assert {f.name for f in dataclasses.fields(UpdateSettings)} <= {f.name for f in dataclasses.fields(PPOConfig)}
    assert all(getattr(settings, f.name) == getattr(ppo, f.name) for f in dataclasses.fields(UpdateSettings))
    wider = dataclasses.make_dataclass("UpdateSettings", [("not_a_ppo_key", int)], bases=(UpdateSettings,),
                                       frozen=True)
    with pytest.raises(AttributeError, match="not_a_ppo_key"):
        wider.of(ppo)


def test_the_engine_rollout_takes_gamma_and_lambda_from_the_ppo_config():
    from pgbaselines.engine.rollout import RolloutSettings

    ppo = PPOConfig(gamma=0.97, gae_lambda=0.8, n_envs=2, **SMALL)
    settings = RolloutSettings.of(ppo)
    assert (settings.gamma, settings.gae_lambda, settings.n_steps, settings.n_envs) == (0.97, 0.8, 16, 2)
    wider = dataclasses.make_dataclass("RolloutSettings", [("not_a_ppo_key", int)], bases=(RolloutSettings,),
                                       frozen=True)
    with pytest.raises(AttributeError, match="not_a_ppo_key"):
        wider.of(ppo)


def _cell(ppo: PPOConfig, built_with: PPOConfig | None = None):
    from pgbaselines.engine.cell import CellTrainer

    trials = [dataclasses.replace(_trial(built_with or ppo), seed=s, engine="vectorized") for s in (0, 1)]
    return CellTrainer([build_model(t) for t in trials], [0, 1], "Pendulum-v1", None, ppo, "v2")


def test_every_rollout_a_baseline_sees_carries_the_ppo_gamma_and_lambda(monkeypatch: pytest.MonkeyPatch):
    from pgbaselines.baselines import Baseline

    seen = []

    def spy(self, rollout):
        seen.append((rollout.gamma, rollout.gae_lambda, rollout.n_steps, rollout.n_envs))
        return {}

    monkeypatch.setattr(Baseline, "fit_before_update", spy)
    ppo = PPOConfig(gamma=0.97, gae_lambda=0.8, **SMALL)
    trainer = _cell(ppo)  # the vectorised engine: both seeds' rollouts
    assert trainer.collector.gamma == 0.97
    trainer.iterate()
    build_model(_trial(ppo)).learn(16)  # the sb3 engine: SB3's gamma and gae_lambda, set from the same config
    assert seen == [(0.97, 0.8, 16, 1)] * 3


def test_the_engine_refuses_models_built_with_other_settings():
    with pytest.raises(ValueError, match=r"other PPO settings than the cell's: \{'gamma': 0\.998\}"):
        _cell(PPOConfig(gamma=0.97, **SMALL), built_with=PPOConfig(**SMALL))


DOC = {"name": "t", "envs": ["Pendulum-v1"], "baselines": ["vpi"], "seeds": [0, 1], "iterations": 3,
       "ppo": {"n_steps": 64, "batch_size": 32}, "engine": "vectorized", "env_seeding": "v1", "save_model": False}


def test_experiment_wide_keys_reach_every_trial():
    exp = experiment_from_document(DOC)
    wide = {f.name for f in dataclasses.fields(TrialConfig) if f.metadata.get("experiment_wide")}
    assert wide == {"iterations", "save_model", "tensorboard", "engine", "env_seeding", "device"}
    for trial in exp.trials():
        assert {name: getattr(trial, name) for name in wide} == {name: getattr(exp, name) for name in wide}
    assert exp.trials()[0].engine == "vectorized" and exp.trials()[0].iterations == 3


def _extended_experiment(annotation: object, default: object) -> type:
    """Experiment with one more field, as a contributor would add it (nothing else edited)."""
    return dataclasses.make_dataclass("Experiment", [("probe", annotation, doc_field(default, "a new key"))],
                                      bases=(Experiment,), frozen=True)


def test_a_new_experiment_field_is_a_key_of_the_experiment_file(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(run_config, "Experiment", _extended_experiment(tuple[int, ...], (1,)))
    exp = experiment_from_document({**DOC, "probe": [4, 5]})
    assert exp.probe == (4, 5) and exp.raw["probe"] == [4, 5]  # typed, and in the run folder's document
    assert experiment_from_document(DOC).probe == (1,)  # the field's default is the key's
    assert experiment_from_document(DOC).raw["probe"] == [1]
    for value, message in ((3, "experiment key 'probe' must be a list, got 3"),
                           ([4, "x"], r"probe\[1\]: expected an integer, got 'x'"),
                           ([True], r"probe\[0\]: expected an integer, got True")):
        with pytest.raises(ConfigError, match=message):
            experiment_from_document({**DOC, "probe": value})
    with pytest.raises(ConfigError, match=r"unknown experiment key 'prob'; valid keys: .*, probe, "):
        experiment_from_document({**DOC, "prob": 1})


def test_every_experiment_key_is_a_documented_field():
    keys = {f.name: f for f, _ in run_config.document_fields()}
    assert set(keys) == {f.name for f in dataclasses.fields(Experiment) if f.name not in ("raw", "selection")} | {
        f.name for f in dataclasses.fields(run_config.DocumentKeys)}
    assert all(f.metadata["doc"] for f in keys.values())
    # the document-only keys are the ones their readers look up
    from pgbaselines.run.cells import CELL_KEY
    from pgbaselines.run.claims import CLAIM_KEY, EXCLUDED_KEY, SEQUENTIAL_KEY
    from pgbaselines.run.sweep import SWEEP_KEY

    assert {f.name for f in dataclasses.fields(run_config.DocumentKeys)} == {
        run_config.BOOTSTRAP_REPS_KEY, *run_config.TUNE_KEYS, CLAIM_KEY, EXCLUDED_KEY, SEQUENTIAL_KEY, SWEEP_KEY}
    assert CELL_KEY in keys and not {f.name for f in dataclasses.fields(Experiment)} & {
        f.name for f in dataclasses.fields(run_config.DocumentKeys)}


def test_a_new_float_field_takes_toml_numbers(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(run_config, "Experiment", _extended_experiment(float, 0.5))
    exp = experiment_from_document({**DOC, "probe": 2})
    assert exp.probe == 2.0 and isinstance(exp.probe, float)
    for value in (True, "2"):
        with pytest.raises(ConfigError, match="experiment key 'probe' must be a float"):
            experiment_from_document({**DOC, "probe": value})


def test_a_field_of_no_toml_type_fails_at_load(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(run_config, "Experiment", _extended_experiment(float | None, None))
    with pytest.raises(TypeError, match=r"Experiment.probe: no TOML type"):
        experiment_from_document({**DOC, "probe": 1.0})


def test_a_new_experiment_wide_key_reaches_every_trial(monkeypatch: pytest.MonkeyPatch):
    trial_class = dataclasses.make_dataclass(
        "TrialConfig", [("probe", int, doc_field(0, "a new key", experiment_wide=True))], bases=(TrialConfig,),
        frozen=True)
    monkeypatch.setattr(run_config, "TrialConfig", trial_class)
    monkeypatch.setattr(run_config, "Experiment", _extended_experiment(int, 0))
    # from the experiment file to every trial, through the fields of the same name only
    assert [t.probe for t in experiment_from_document({**DOC, "probe": 5}).trials()] == [5, 5]
    assert [t.probe for t in experiment_from_document(DOC).trials()] == [0, 0]


def test_a_trial_of_vpi_trains_as_stock_ppo_with_the_same_settings():
    """The trial path (PPOConfig → model_kwargs → BaselinePPO) is stock SB3 PPO given every key."""
    from stable_baselines3 import PPO

    from pgbaselines.envs import copy_seeds, make_vec, reseed_copies

    ppo = PPOConfig(n_steps=32, n_envs=2, batch_size=16, n_epochs=2, learning_rate=1e-3, gamma=0.99,
                    gae_lambda=0.9, clip_range=0.3, ent_coef=0.01, vf_coef=0.4, max_grad_norm=0.7, target_kl=0.5,
                    net_arch=(16, 16), activation="relu")
    trial = _trial(ppo)
    ours = build_model(trial)
    ours.learn(128)  # before the stock model is built: both draw from torch's global generator, seeded at set-up
    env = make_vec(trial.env_id, 2, seeds=copy_seeds(trial.seed, 2, trial.env_seeding))
    stock = PPO("MlpPolicy", env, n_steps=32, batch_size=16, n_epochs=2, learning_rate=1e-3, gamma=0.99,
                gae_lambda=0.9, clip_range=0.3, ent_coef=0.01, vf_coef=0.4, max_grad_norm=0.7, target_kl=0.5,
                normalize_advantage=True, policy_kwargs={"net_arch": [16, 16], "activation_fn": th.nn.ReLU},
                seed=0, device="cpu")
    # SB3's set_random_seed reset the copies to seed + i; the trial's copies get the scheme's seeds
    reseed_copies(stock.env, copy_seeds(trial.seed, 2, trial.env_seeding))
    stock.learn(128)
    theirs = stock.policy.state_dict()
    assert all(th.equal(tensor, theirs[name]) for name, tensor in ours.policy.state_dict().items())


def test_the_baseline_context_is_filled_by_name(monkeypatch: pytest.MonkeyPatch):
    from pgbaselines.baselines import BaselineContext
    from pgbaselines.harness import ppo as harness_ppo

    ppo = PPOConfig(gamma=0.97, gae_lambda=0.8, normalize_advantage=False, ent_coef=0.02, **SMALL)
    ctx = build_model(_trial(ppo)).baseline.ctx
    assert (ctx.gamma, ctx.gae_lambda, ctx.n_steps, ctx.n_envs, ctx.normalize_advantage) == (0.97, 0.8, 16, 1, False)
    # a field the context gains arrives from the model's attribute of the same name
    wider = dataclasses.make_dataclass("BaselineContext", [("ent_coef", float, 0.0)], bases=(BaselineContext,))
    monkeypatch.setattr(harness_ppo, "BaselineContext", wider)
    assert build_model(_trial(ppo)).baseline.ctx.ent_coef == 0.02
