"""BaselinePPO: bit-identity with stock PPO, GAE by hand, the plug-in hooks, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from pgbaselines import BaselinePPO
from pgbaselines.baselines import Baseline, Minibatch, Rollout, compute_gae
from pgbaselines.core.config_tools import ConfigError

TINY = dict(n_steps=32, batch_size=16, n_epochs=2, seed=7, device="cpu")


def _train(cls, total=128, **kwargs):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=7)
    model = cls("MlpPolicy", env, **TINY, **kwargs)
    model.learn(total)
    return model


def test_vpi_is_bit_identical_to_stock_ppo():
    stock = _train(PPO)
    ours = _train(BaselinePPO, baseline="vpi")
    stock_state, our_state = stock.policy.state_dict(), ours.policy.state_dict()
    assert stock_state.keys() == our_state.keys()
    for name, tensor in stock_state.items():
        assert th.equal(tensor, our_state[name]), name
    assert np.array_equal(stock.rollout_buffer.advantages, ours.rollout_buffer.advantages)


def test_gae_matches_hand_computation():
    rewards = np.array([[1.0], [0.0], [2.0]], dtype=np.float32)
    values = np.array([[0.5], [0.2], [0.1]], dtype=np.float32)
    no_starts = np.zeros((3, 1), dtype=np.float32)
    last_values, last_dones = np.array([0.3], dtype=np.float32), np.array([False])
    adv = compute_gae(rewards, values, no_starts, last_values, last_dones, gamma=0.9, gae_lambda=0.8)
    # δ2 = 2 + .9·.3 − .1 = 2.17; δ1 = .9·.1 − .2 = −.11; δ0 = 1 + .9·.2 − .5 = .68; A_t = δ_t + .72·A_{t+1}
    np.testing.assert_allclose(adv[:, 0], [0.68 + 0.72 * (-0.11 + 0.72 * 2.17), -0.11 + 0.72 * 2.17, 2.17], rtol=1e-6)
    starts = no_starts.copy()
    starts[2] = 1.0  # the episode ended after step 1: no bootstrap from step 2 into step 1
    adv = compute_gae(rewards, values, starts, last_values, last_dones, gamma=0.9, gae_lambda=0.8)
    np.testing.assert_allclose(adv[:, 0], [0.68 + 0.72 * -0.2, -0.2, 2.17], rtol=1e-6)


class _RecordingBaseline(Baseline):
    summary = "records the rollout it is given"
    rollout: Rollout | None = None

    def advantages(self, rollout: Rollout) -> np.ndarray:
        self.rollout = rollout
        return rollout.critic_advantages


def test_rollout_gae_reproduces_sb3_buffer_exactly():
    plugin = _RecordingBaseline()
    _train(BaselinePPO, total=64, baseline=plugin)
    rollout = plugin.rollout
    assert rollout is not None and rollout.rewards.shape == (32, 2)
    again = rollout.gae(rollout.values, rollout.last_values)
    assert np.array_equal(again, rollout.critic_advantages)
    assert np.array_equal(rollout.returns, rollout.critic_advantages + rollout.values)
    # The flat order of Rollout.flatten is the order the minibatch indices refer to.
    assert np.array_equal(Rollout.flatten(rollout.rewards)[[0, 32]], rollout.rewards[0, [0, 1]])


class _ShiftBaseline(Baseline):
    """A test plug-in: subtracts a constant from the advantages and counts hook calls."""

    summary = "test"

    def __init__(self) -> None:
        super().__init__()
        self.calls = {"fit_before": 0, "advantages": 0, "loss": 0, "fit_after": 0}
        self.seen_indices: list[np.ndarray] = []

    def fit_before_update(self, rollout: Rollout) -> dict[str, float]:
        self.calls["fit_before"] += 1
        return {"marker": 1.5}

    def advantages(self, rollout: Rollout) -> np.ndarray:
        self.calls["advantages"] += 1
        self.expected = rollout.gae(rollout.values, rollout.last_values) - 1.0
        return rollout.critic_advantages - 1.0

    def policy_loss(self, mb: Minibatch) -> th.Tensor:
        self.calls["loss"] += 1
        self.seen_indices.append(mb.indices)
        assert mb.distribution.distribution.mean.requires_grad
        return mb.clipped_surrogate

    def fit_after_update(self, rollout: Rollout) -> dict[str, float]:
        self.calls["fit_after"] += 1
        return {}


def test_baseline_hooks_are_called_and_shift_the_advantage():
    plugin = _ShiftBaseline()
    plugin.name = "shift"
    model = _train(BaselinePPO, total=64, baseline=plugin)  # one iteration of 32 × 2 steps
    assert plugin.calls == {"fit_before": 1, "advantages": 1, "loss": 2 * 4, "fit_after": 1}
    # After training SB3 has flattened the buffer (env-major), the order Rollout.flatten uses.
    np.testing.assert_allclose(model.rollout_buffer.advantages[:, 0], Rollout.flatten(plugin.expected))
    # Every flat sample index appears once per epoch.
    assert sorted(np.concatenate(plugin.seen_indices[:4]).tolist()) == list(range(64))
    metrics = model.last_iteration_metrics
    assert metrics["baseline/marker"] == 1.5
    assert metrics["advantage/mean"] == pytest.approx(float(model.rollout_buffer.advantages.mean()), rel=1e-5)
    for key in ("advantage/p5", "advantage/p95", "advantage/frac_positive", "pg/variance", "train/approx_kl"):
        assert np.isfinite(metrics[key]), key


def test_policy_gradient_variance_matches_definition():
    from pgbaselines.harness.metrics import policy_gradient_variance

    grads = [th.tensor([1.0, 0.0]), th.tensor([3.0, 2.0]), th.tensor([2.0, 1.0])]
    out = policy_gradient_variance(grads)
    # mean (2, 1); squared deviations 2 + 2 + 0 = 4; / (M − 1) = 2
    assert out["pg/variance"] == pytest.approx(2.0)
    assert out["pg/mean_norm_sq"] == pytest.approx(5.0)


def test_save_load_roundtrip_keeps_baseline_and_parameters(tmp_path):
    model = _train(BaselinePPO, total=64)
    model.save(tmp_path / "m")
    loaded = BaselinePPO.load(tmp_path / "m.zip")
    assert loaded.baseline_name == "vpi"
    for name, tensor in model.policy.state_dict().items():
        assert th.equal(tensor, loaded.policy.state_dict()[name])
    obs = np.zeros((1, 3), dtype=np.float32)
    assert np.array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


def test_baseline_needing_task_spec_fails_clearly_on_plain_gym_env():
    class NeedsSpec(Baseline):
        requires_task_spec = True

    NeedsSpec.name = "needs-spec"
    with pytest.raises(ConfigError, match=r"needs the env's TaskSpec"):
        BaselinePPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1), baseline=NeedsSpec(), device="cpu")


def test_unknown_baseline_name_lists_known_ones():
    with pytest.raises(ConfigError, match=r"known baselines: .*vpi"):
        BaselinePPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1), baseline="nope", device="cpu")


class _Spy(Baseline):
    """The critic's advantage, keeping the rollouts it saw."""

    name = "spy"

    def __init__(self) -> None:
        super().__init__()
        self.rollouts: list[tuple[Rollout, np.ndarray]] = []

    def advantages(self, rollout: Rollout) -> np.ndarray:
        self.rollouts.append((rollout, np.array(rollout.rewards, copy=True)))
        return rollout.critic_advantages


def test_time_limit_ends_carry_the_env_reward_before_sb3s_bootstrap():
    from pgbaselines.envs import make_vec

    spy = _Spy()
    env = make_vec("pgbaselines/CarNav-v1", 2, seed=3, config={"max_episode_steps": 7})
    model = BaselinePPO("MlpPolicy", env, baseline=spy, n_steps=20, batch_size=20, n_epochs=1, seed=3, device="cpu",
                        policy_kwargs={"log_std_init": -3.0})  # small σ: the car creeps, episodes time out
    model.learn(40)
    ends = [(r, rewards, k, e) for r, rewards in spy.rollouts for k, e in r.truncations.items()]
    assert len(ends) >= 4
    for rollout, rewards, (step, env_i), end in ends:
        assert end.reward == -400.0  # CarNav-v1's timeout step, as the env paid it
        with th.no_grad():
            v_pi = model.gamma * float(model.policy.predict_values(model.policy.obs_to_tensor(end.observation)[0]))
        # SB3 added γ V^π(final) (with the policy of that rollout, so only approximately now)
        assert rewards[step, env_i] != end.reward
        assert abs(rewards[step, env_i] - end.reward - v_pi) < 50.0
        assert rollout.rewards_at_truncation(None)[step, env_i] == -400.0
        assert rollout.rewards_at_truncation(lambda o: np.full(len(o), 10.0))[step, env_i] == pytest.approx(
            -400.0 + model.gamma * 10.0)


def test_observation_normalisation_and_initial_sigma():
    from pgbaselines.envs import make_vec
    from pgbaselines.harness.obs_norm import NormalizedObservations

    env = make_vec("pgbaselines/QuadTrap-v1", 2, seed=0)
    model = BaselinePPO("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu",
                        policy_kwargs={"features_extractor_class": NormalizedObservations,
                                       "features_extractor_kwargs": {"clip": 5.0}, "log_std_init": np.log(0.25)})
    assert th.allclose(th.exp(model.policy.log_std), th.full((2,), 0.25))
    ext = model.policy.features_extractor
    model.learn(32)  # one rollout of 32 × 2 observations, then the update
    obs = model.rollout_buffer.observations.reshape(-1, ext.mean.shape[0])
    # Chan's update from the prior (mean 0, var 1, count 1e-4): the batch statistics, to ~1e-5
    np.testing.assert_allclose(ext.mean.numpy(), obs.mean(axis=0), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ext.var.numpy(), obs.var(axis=0), rtol=1e-3, atol=1e-4)
    x = th.as_tensor(obs[:3])
    want = th.clamp((x - ext.mean.float()) / th.sqrt(ext.var.float() + 1e-8), -5, 5)
    assert th.allclose(ext(x), want)
    # the statistics travel with the policy's state
    assert {"features_extractor.mean", "features_extractor.var", "features_extractor.count"} <= set(
        model.policy.state_dict())
