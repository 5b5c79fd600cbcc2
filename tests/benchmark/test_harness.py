"""BaselinePPO: bit-identity with stock PPO, GAE by hand, the plug-in hooks, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from pgbaselines import BaselinePPO
from pgbaselines.baselines import Baseline, Minibatch, Rollout, compute_gae
from pgbaselines.envs.config_tools import ConfigError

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
    from pgbaselines.metrics import policy_gradient_variance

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
