"""The OC information used two more ways: ``oc-shaping`` (potential-based shaping, Φ = V_oc) on a
hand-computed 3-step rollout, and ``oc-init`` (the critic distilled to V_oc) on a tiny case."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from pgbaselines.baselines import make_baseline
from pgbaselines.baselines.base import Rollout, TimeLimitEnd, compute_gae
from pgbaselines.baselines.oc.baseline_shaping import shaped_rewards
from pgbaselines.baselines.oc.fit import Features, ValueFunction
from pgbaselines.baselines.oc.pipeline import problem_and_key
from pgbaselines.core.config_tools import ConfigError

GAMMA = 0.9


def _phi(obs: np.ndarray) -> np.ndarray:
    """A known potential: Φ(s) = the observation's first component."""
    return np.asarray(obs, dtype=np.float64)[..., 0]


def _three_steps() -> Rollout:
    """Three envs, three steps, Φ(s) = obs[0]:
    env 0: Φ 10, 20, 30; reward −400 at step 2, a termination (a crash);
    env 1: Φ 5, 7, 9; cut by the time limit at step 2 (env reward −400, true final state Φ 11), SB3
           added γ V^π(final) = γ · 50 to that reward;
    env 2: an episode terminates at step 0 (+1000, the goal); the next one starts at step 1
           (Φ 4, 6) and goes on past the rollout (last observation Φ 8)."""
    phi = np.array([[10.0, 5.0, 3.0], [20.0, 7.0, 4.0], [30.0, 9.0, 6.0]], dtype=np.float32)
    obs = np.zeros((3, 3, 4), dtype=np.float32)
    obs[..., 0] = phi
    rewards = np.array([[0.0, 0.0, 1000.0], [0.0, 0.0, 0.0], [-400.0, -400.0 + GAMMA * 50.0, 0.0]], dtype=np.float32)
    starts = np.zeros((3, 3), dtype=np.float32)
    starts[0] = 1.0
    starts[1, 2] = 1.0
    last = np.zeros((3, 4), dtype=np.float32)
    last[:, 0] = [99.0, 99.0, 8.0]  # envs 0 and 1: the reset state of a new episode (not used)
    final = np.zeros(4, dtype=np.float32)
    final[0] = 11.0
    z = np.zeros((3, 3), dtype=np.float32)
    values = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]], dtype=np.float32)
    return Rollout(observations=obs, actions=np.zeros((3, 3, 2), dtype=np.float32), rewards=rewards,
                   episode_starts=starts, values=values, log_probs=z, returns=z, critic_advantages=z,
                   last_observations=last, last_values=np.array([0.5, 0.5, 12.0], dtype=np.float32),
                   last_dones=np.array([1.0, 1.0, 0.0], dtype=np.float32), gamma=GAMMA, gae_lambda=0.95,
                   truncations={(2, 1): TimeLimitEnd(final, -400.0)})


# r′ = r + γ Φ(s′) − Φ(s), worked by hand (γ = 0.9)
EXPECTED = np.array([
    [0 + 0.9 * 20 - 10, 0 + 0.9 * 7 - 5, 1000 + 0 - 3],           # env 2 terminated: Φ(s′) = 0
    [0 + 0.9 * 30 - 20, 0 + 0.9 * 9 - 7, 0 + 0.9 * 6 - 4],
    [-400 + 0 - 30, -400 + 0.9 * 50 + 0.9 * 11 - 9, 0 + 0.9 * 8 - 6],  # env 0 crash: Φ(s′) = 0; env 1 truncated
])


def test_shaped_rewards_by_hand():
    rewards, shaping = shaped_rewards(_three_steps(), _phi)
    np.testing.assert_allclose(rewards, EXPECTED, rtol=0, atol=1e-4)
    np.testing.assert_allclose(shaping, EXPECTED - _three_steps().rewards, rtol=0, atol=1e-4)


def test_terminal_and_truncation_differ():
    """A truncation keeps γ Φ(final) (the task goes on); the same step as a termination does not."""
    r = _three_steps()
    as_terminal = Rollout(**{**r.__dict__, "truncations": {}})
    with_truncation, _ = shaped_rewards(r, _phi)
    terminal, _ = shaped_rewards(as_terminal, _phi)
    assert terminal[2, 1] == pytest.approx(with_truncation[2, 1] - GAMMA * 11.0, abs=1e-4)
    np.testing.assert_array_equal(np.delete(terminal.ravel(), 7), np.delete(with_truncation.ravel(), 7))


def test_telescoping_within_an_episode():
    """Over env 0's whole episode the discounted shaping terms sum to −Φ(s_0) (Ng et al.'s argument)."""
    _, shaping = shaped_rewards(_three_steps(), _phi)
    assert float(sum(GAMMA**t * shaping[t, 0] for t in range(3))) == pytest.approx(-10.0, abs=1e-4)


def test_shaping_baseline_advantages_and_critic_targets():
    b = make_baseline("oc-shaping", {})
    b.value = _phi  # a hand-made potential stands in for V_oc
    r = _three_steps()
    adv = b.advantages(r)
    expected = compute_gae(EXPECTED.astype(np.float32), r.values, r.episode_starts, r.last_values, r.last_dones,
                           GAMMA, 0.95)
    np.testing.assert_allclose(adv, expected, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(b.critic_returns(r), expected + r.values, rtol=1e-6, atol=1e-4)
    assert b.fit_after_update(r)["shaping_mean"] == pytest.approx(float(np.mean(EXPECTED - r.rewards)), abs=1e-4)
    with pytest.raises(RuntimeError, match="must follow advantages"):
        b.critic_returns(r)  # the targets belong to one advantages call


# ---- oc-init --------------------------------------------------------------------------------------
def _hand_value(obs_size: int) -> ValueFunction:
    """A smooth V_oc of (x, y, θ) in [0, 200] roughly: a random 8-unit tanh MLP."""
    rng = np.random.default_rng(3)
    feats = Features("oc_state", (0, 1, 2), (False, False, True), obs_size)
    weights = [rng.normal(size=(8, 4)) * 0.5, rng.normal(size=8), rng.normal(size=(1, 8)), rng.normal(size=1)]
    norm = {"x_mean": np.zeros(4), "x_std": np.full(4, 3.0), "y_mean": np.array(100.0), "y_std": np.array(50.0)}
    return ValueFunction(feats, (8,), weights, norm, ("x", "y", "theta"))


def _model(baseline: object, seed: int = 0) -> object:
    from pgbaselines.envs import make_vec
    from pgbaselines.harness import BaselinePPO
    from pgbaselines.harness.obs_norm import NormalizedObservations

    return BaselinePPO("MlpPolicy", make_vec("pgbaselines/CarNav-v1", 1, seed=seed), baseline=baseline, seed=seed,
                       n_steps=64, batch_size=32, n_epochs=1, device="cpu",
                       policy_kwargs={"features_extractor_class": NormalizedObservations, "net_arch": [64, 64]})


def _oc_init(car: object, **config: object) -> object:
    b = make_baseline("oc-init", {"init_episodes": 6, "init_steps": 400, **config})
    b.value = _hand_value(car.observation_size)
    b.cache_key = problem_and_key(car, b.config.value_config())[2]  # the V_oc "in the cache": no solving
    return b


def test_distillation_reaches_v_oc_on_the_value_path_only(car):
    b = _oc_init(car)
    model = _model(b)
    d = b.distillation
    # the bound: RMSE below 20 % of V_oc's spread on the fitted states, and a third of the error
    # before (the one held-out episode of this tiny case lies elsewhere: its error is only reported)
    assert d["states"] > 100 and d["held_out_states"] > 10 and np.isfinite(d["val_rmse"]), d
    assert d["error_ratio"] < 0.2 and d["rmse"] < d["rmse_before"] / 3, d
    plain = _model("vpi")  # the same seed: the same initial weights
    trained = dict(model.policy.named_parameters())
    critic = ("value_net.", "mlp_extractor.value_net.")
    for name, p in plain.policy.named_parameters():
        same = th.equal(p, trained[name])
        assert same != name.startswith(critic), name  # the actor untouched, the critic moved
    extractor = model.policy.features_extractor
    # every state, fitted or held out, folded into the statistics
    assert float(extractor.count) == pytest.approx(d["states"] + d["held_out_states"] + 1e-4)
    assert b.trial_info()["oc_init_rmse"] == d["rmse"]


def test_the_engine_starts_from_the_distilled_critic(car):
    from pgbaselines.engine.stacked import StackedActorCritic

    model = _model(_oc_init(car))
    obs = np.random.default_rng(0).uniform(-4, 4, size=(1, 50, car.observation_size)).astype(np.float32)
    stacked = StackedActorCritic([model.policy], "tanh")
    with th.no_grad():
        sb3 = model.policy.predict_values(th.as_tensor(obs[0])).numpy()[:, 0]
    np.testing.assert_allclose(stacked.values_np(obs)[0], sb3, rtol=1e-4, atol=1e-3)


def test_distillation_is_a_function_of_the_seed(car):
    a, b, c = (_model(_oc_init(car, init_steps=50), seed=s) for s in (0, 0, 1))
    va, vb, vc = (dict(m.policy.named_parameters())["value_net.weight"] for m in (a, b, c))
    assert th.equal(va, vb) and not th.equal(va, vc)


def test_a_restored_oc_init_does_not_distil_again(car):
    b = _oc_init(car, init_steps=50)
    _model(b)
    fresh = make_baseline("oc-init", b.config)
    fresh.load_state_dict(b.state_dict())
    fresh.value.attach_task(car)
    model = _model(fresh)
    assert fresh.distillation == b.distillation
    plain = _model("vpi")  # nothing distilled: the critic is the freshly initialised one
    assert th.equal(model.policy.value_net.weight, plain.policy.value_net.weight)


@pytest.mark.parametrize(("key", "value"), [("init_steps", 0), ("init_episodes", -1), ("init_lr", 0.0),
                                            ("init_batch_size", 0)])
def test_bad_distillation_keys(key, value):
    with pytest.raises(ConfigError, match=key):
        make_baseline("oc-init", {key: value})


# ---- oc-shaping through both engines ---------------------------------------------------------------
def _oc_shaping(car: object) -> object:
    b = make_baseline("oc-shaping", {})
    b.value = _hand_value(car.observation_size)
    b.cache_key = problem_and_key(car, b.config.value_config())[2]
    return b


def test_sb3_critic_learns_shaped_returns_and_episode_returns_stay_the_envs(car):
    b = _oc_shaping(car)
    model = _model(b)
    model.learn(192)
    buf = model.rollout_buffer
    rollout = model._rollout_view()
    shaped, _ = shaped_rewards(rollout, b.value)
    adv = compute_gae(shaped, buf.values, buf.episode_starts, buf.last_values, buf.last_dones, model.gamma,
                      model.gae_lambda)
    np.testing.assert_allclose(buf.returns, adv + buf.values, rtol=1e-5, atol=1e-3)  # the critic's targets
    np.testing.assert_allclose(buf.advantages, adv, rtol=1e-5, atol=1e-3)
    assert not np.allclose(shaped, buf.rewards, atol=1.0)  # the buffer keeps the env's rewards
    ended = [info["r"] for info in model.ep_info_buffer]
    assert ended and set(ended) <= {-400.0, 1000.0}  # Monitor's returns: the env's sparse rewards, unshaped


def test_engine_critic_learns_shaped_returns(car, monkeypatch):
    import pgbaselines.engine.cell as cell
    from pgbaselines.run.config import PPOConfig

    seen = {}
    real = cell.ppo_update

    def spy(net, optimizer, batch, *args, **kwargs):
        seen["returns"] = batch.returns.numpy().copy()
        return real(net, optimizer, batch, *args, **kwargs)

    monkeypatch.setattr(cell, "ppo_update", spy)
    b = _oc_shaping(car)
    ppo = PPOConfig(n_steps=64, batch_size=32, n_epochs=1, gamma=0.99)  # the model's (SB3's default γ)
    trainer = cell.CellTrainer([_model(b)], [0], "pgbaselines/CarNav-v1", None, ppo, "v2")
    rollout = trainer.collector.collect()
    values = rollout.values
    trainer.update(rollout)
    ro = trainer._seed_rollouts(rollout, np.zeros_like(values), np.zeros_like(values))[0]
    shaped, _ = shaped_rewards(ro, b.value)
    adv = compute_gae(shaped, values, rollout.episode_starts, rollout.last_values, rollout.last_dones,
                      trainer.gamma, trainer.gae_lambda)
    np.testing.assert_allclose(seen["returns"][0], Rollout.flatten(adv + values), rtol=1e-5, atol=1e-3)
