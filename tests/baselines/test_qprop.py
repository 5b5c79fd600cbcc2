"""Q-Prop: Taylor term, η rules, analytic term and TD targets by hand; replay feed; training; save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env

from pgbaselines import BaselinePPO
from pgbaselines.baselines import SeedPolicies, make_baseline
from pgbaselines.baselines._nets import StateActionMLP
from pgbaselines.baselines.qprop import (
    BoxedActionQ,
    QPropConfig,
    QPropCritic,
    QPropGroup,
    qprop_analytic_term,
    qprop_eta,
    taylor_control_variate,
    td_targets,
)
from pgbaselines.core.config_tools import ConfigError

TINY = dict(n_steps=32, batch_size=32, n_epochs=2, seed=5, device="cpu")


def random_q(seed: int = 0) -> StateActionMLP:
    th.manual_seed(seed)
    net = StateActionMLP(3, 2, (8, 6))
    th.nn.init.normal_(net.out.weight)
    th.nn.init.normal_(net.out.bias)
    return net.double()


def hand_action_gradient(net: StateActionMLP, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """∇_a Q = s_out · W₂[:, h₁:]ᵀ (w₃ ⊙ 1[z₂ > 0])."""
    with th.no_grad():
        h1 = th.relu(obs @ net.layer1.weight.T + net.layer1.bias)
        z2 = th.cat([h1, actions], -1) @ net.layer2.weight.T + net.layer2.bias
        return net.out_std * ((z2 > 0) * net.out.weight[0]) @ net.layer2.weight[:, h1.shape[1]:]


def _data(n: int = 6):
    g = th.Generator().manual_seed(2)
    obs, mu = th.randn(n, 3, generator=g, dtype=th.float64), th.randn(n, 2, generator=g, dtype=th.float64)
    actions = mu + 0.5 * th.randn(n, 2, generator=g, dtype=th.float64)
    return obs, mu, actions


def test_taylor_control_variate_by_hand():
    q = random_q()
    obs, mu, actions = _data()
    cv, grad = taylor_control_variate(q, obs, actions, mu, reward_scale=0.1)
    expected_grad = hand_action_gradient(q, obs, mu) / 0.1
    th.testing.assert_close(grad, expected_grad)
    th.testing.assert_close(cv, (expected_grad * (actions - mu)).sum(-1))


def test_boxed_q_sees_the_executed_action_and_has_no_slope_past_the_bounds():
    """Q_w∘clip: equal values for an action and its clipped twin; Ā's slope and the analytic
    term's gradient vanish along a dimension whose μ lies outside the box, and are Q_w's own
    inside it."""
    q = random_q()
    boxed = BoxedActionQ(q, np.array([-1.0, -1.0]), np.array([1.0, 1.0])).double()
    obs = th.randn(4, 3, dtype=th.float64)
    mu = th.tensor([[0.2, 3.0], [-0.5, 0.1], [-4.0, 0.3], [0.9, -0.9]], dtype=th.float64)
    actions = mu + 0.3
    with th.no_grad():
        th.testing.assert_close(boxed(obs, mu), q(obs, mu.clamp(-1, 1)))
    _, grad = taylor_control_variate(boxed, obs, actions, mu)
    inside = (mu.abs() < 1).double()
    th.testing.assert_close(grad, hand_action_gradient(q, obs, mu.clamp(-1, 1)) * inside)
    mu_leaf = mu.clone().requires_grad_(True)
    (d_mu,) = th.autograd.grad(qprop_analytic_term(boxed, obs, mu_leaf).sum(), mu_leaf)
    th.testing.assert_close(d_mu, grad)


def test_critic_fits_and_bootstraps_on_clipped_actions():
    """The TD regression and its target both evaluate Q at clip(a): a replay of out-of-box
    actions and an out-of-box μ(s′) give the same fit as their clipped twins."""
    rng = np.random.default_rng(0)
    n = 64
    obs, next_obs = rng.normal(size=(n, 3)).astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32)
    raw_actions = (3.0 * rng.normal(size=(n, 2))).astype(np.float32)
    rewards = rng.normal(size=n).astype(np.float32)
    box = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def fitted(actions: np.ndarray, mu_offset: float) -> th.Tensor:
        replay = ReplayBuffer(n, spaces.Box(-np.inf, np.inf, (3,), np.float32), box, "cpu", n_envs=1)
        for i in range(n):
            replay.add(obs[i:i + 1], next_obs[i:i + 1], actions[i:i + 1], rewards[i:i + 1], np.zeros(1), [{}])
        critic = QPropCritic(QPropConfig(critic_steps=5, critic_batch_size=16, tau=0.5), 3, 2, gamma=0.9, seed=1,
                             action_bounds=(box.low, box.high))
        policy = SeedPolicies(lambda s: (th.full((*s.shape[:2], 2), 1.0 + mu_offset), th.ones(1, 2)), th.device("cpu"))
        group = QPropGroup([critic], [replay], policy)
        group.fit()
        group.sync()
        return th.cat([p.detach().flatten() for p in critic.q.parameters()])

    th.testing.assert_close(fitted(raw_actions, 5.0), fitted(np.clip(raw_actions, -1, 1), 0.0))


def test_eta_rules_on_hand_made_arrays():
    adv = th.tensor([1.0, -2.0, 3.0, -1.0, 0.0, 2.0])
    cv = th.tensor([0.5, -1.0, -2.0, 4.0, 1.0, 0.0])
    # products:  0.5,  2.0, -6.0, -4.0, 0.0, 0.0
    assert qprop_eta(adv, cv, "ones").tolist() == [1, 1, 1, 1, 1, 1]
    assert qprop_eta(adv, cv, "conservative").tolist() == [1, 1, 0, 0, 0, 0]
    assert qprop_eta(adv, cv, "aggressive").tolist() == [1, 1, -1, -1, 0, 0]


def test_analytic_term_gradient_is_grad_q_times_dmu_dtheta():
    q = random_q()
    obs, _, _ = _data()
    w = th.randn(2, 3, dtype=th.float64, requires_grad=True)
    b = th.randn(2, dtype=th.float64, requires_grad=True)
    eta = th.tensor([1.0, 0.0, 1.0, -1.0, 1.0, 0.0], dtype=th.float64)
    term = (eta * qprop_analytic_term(q, obs, obs @ w.T + b, reward_scale=0.5)).mean()
    g_w, g_b = th.autograd.grad(term, [w, b])
    grad_q = eta[:, None] * hand_action_gradient(q, obs, (obs @ w.T + b).detach()) / 0.5
    th.testing.assert_close(g_w, grad_q.T @ obs / len(obs))
    th.testing.assert_close(g_b, grad_q.mean(0))
    (eta * qprop_analytic_term(q, obs, obs @ w.T + b)).mean().backward()
    assert all(p.grad is None for p in q.parameters())  # Q_w frozen


def test_td_targets_by_hand():
    q_target = random_q()
    obs, mu, _ = _data(3)
    rewards = th.tensor([1.0, -2.0, 0.5], dtype=th.float64)
    dones = th.tensor([0.0, 1.0, 0.0], dtype=th.float64)
    y = td_targets(q_target, rewards, obs, mu, dones, gamma=0.9, reward_scale=0.1)
    with th.no_grad():
        q_next = q_target(obs, mu)
    expected = th.stack([0.1 + 0.9 * q_next[0], th.tensor(-0.2, dtype=th.float64), 0.05 + 0.9 * q_next[2]])
    th.testing.assert_close(y, expected)


def test_config_is_strict():
    with pytest.raises(ConfigError, match=r"unknown key 'baseline\.qprop\.etaa'"):
        make_baseline("qprop", {"etaa": "ones"})
    with pytest.raises(ConfigError, match="eta"):
        make_baseline("qprop", {"eta": "adaptive"})
    with pytest.raises(ConfigError, match="tau"):
        make_baseline("qprop", {"tau": 0.0})


def _model(env=None, n_envs=2, ppo=None, **kwargs):
    env = env if env is not None else make_vec_env("Pendulum-v1", n_envs=n_envs, seed=5)
    return BaselinePPO(
        "MlpPolicy", env, baseline="qprop", baseline_kwargs={"critic_steps": 8, **kwargs}, **{**TINY, **(ppo or {})}
    )


def test_replay_feed_stores_unclipped_actions_true_next_states_and_timeouts():
    model = _model(n_envs=1, ppo={"n_steps": 224}, buffer_size=1000)  # Pendulum times out at 200 steps
    seen = []
    model.learn(224, callback=lambda locals_, _: seen.append(locals_["infos"][0].copy()) or True)
    replay, rollout = model.baseline.replay, model.rollout_buffer  # rollout arrays flattened (1 env)
    n = replay.pos
    assert n == 224
    np.testing.assert_array_equal(replay.actions[:n, 0], rollout.actions)
    assert np.abs(rollout.actions).max() > 2.0  # some samples lie outside Pendulum's [-2, 2]: not clipped
    np.testing.assert_array_equal(replay.observations[:n, 0], rollout.observations)
    end = int(np.flatnonzero(replay.dones[:n, 0])[0])
    assert end == 199 and replay.timeouts[end, 0] == 1.0  # a time-limit end, not a terminal state
    np.testing.assert_array_equal(replay.next_observations[end, 0], seen[end]["terminal_observation"])
    np.testing.assert_array_equal(replay.next_observations[: end, 0], rollout.observations[1 : end + 1])
    assert not np.array_equal(replay.next_observations[end, 0], rollout.observations[end + 1])
    keep = np.arange(n) != end  # SB3 adds γ V(terminal) to the timeout reward in its own buffer
    np.testing.assert_array_equal(replay.rewards[:n, 0][keep], rollout.rewards[keep, 0])


@pytest.mark.parametrize("kwargs", [{}, {"eta": "ones", "analytic_scale": "one"}, {"eta": "aggressive"}])
def test_trains_on_pendulum_with_diagnostics(kwargs):
    model = _model(**kwargs)
    model.learn(128)
    metrics = model.last_iteration_metrics
    for key in ("q_loss", "eta_mean", "cov_adv_cv", "corr_adv_cv", "var_ratio"):
        assert np.isfinite(metrics[f"baseline/{key}"]), key
    assert metrics["baseline/replay_size"] == 128


def test_untrained_critic_leaves_training_identical_to_vpi():
    """critic_steps = 0: Q_w ≡ 0 gives Ā = 0 and a zero analytic term, so qprop is vpi bit for bit."""
    vpi = BaselinePPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=2, seed=5), baseline="vpi", **TINY)
    vpi.learn(128)
    qprop = _model(critic_steps=0)
    qprop.learn(128)
    for (name, a), b in zip(vpi.policy.state_dict().items(), qprop.policy.state_dict().values(), strict=True):
        assert th.equal(a, b), name


def test_save_load_restores_networks_and_replay_and_resumes_identically(tmp_path):
    model = _model()
    model.learn(128)
    model.save(tmp_path / "qprop.zip")
    loaded = BaselinePPO.load(tmp_path / "qprop.zip", env=make_vec_env("Pendulum-v1", n_envs=2, seed=5))
    a, b = model.baseline, loaded.baseline

    def assert_same() -> None:
        for net in ("q", "q_target"):
            for (name, x), y in zip(getattr(a.critic, net).state_dict().items(),
                                    getattr(b.critic, net).state_dict().values(), strict=True):
                assert th.equal(x, y), f"{net}.{name}"
        for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
            np.testing.assert_array_equal(getattr(a.replay, name), getattr(b.replay, name), err_msg=name)
        assert (a.replay.pos, a.replay.full) == (b.replay.pos, b.replay.full)

    assert_same()
    assert a.critic.rng.bit_generator.state == b.critic.rng.bit_generator.state
    for m in (model, loaded):
        m.set_env(make_vec_env("Pendulum-v1", n_envs=2, seed=13))
        m.set_random_seed(13)
        m.learn(64, reset_num_timesteps=True)
    assert_same()
    for (name, x), y in zip(model.policy.state_dict().items(), loaded.policy.state_dict().values(), strict=True):
        assert th.equal(x, y), name


@pytest.mark.parametrize("scale", ["std", "one"])
def test_policy_loss_adds_the_scaled_analytic_term(scale):
    from pgbaselines.baselines import Minibatch

    model = _model(analytic_scale=scale, eta="ones", reward_scale=0.5)
    model.learn(64)
    buf, idx = model.rollout_buffer, np.arange(16)
    obs, actions = th.as_tensor(buf.observations[idx]), th.as_tensor(buf.actions[idx])
    dist = model.policy.get_distribution(obs)
    raw = th.as_tensor(buf.advantages[idx])
    mb = Minibatch(obs, actions, dist.log_prob(actions).detach(), raw, raw, idx, dist.log_prob(actions),
                   th.ones(16), dist, 0.2, th.tensor(0.0), model.policy, 0)
    with th.no_grad():
        term = (model.baseline.critic.q(obs, dist.distribution.mean) / 0.5).mean()
    c = 1 / (raw.std() + 1e-8) if scale == "std" else 1.0
    th.testing.assert_close(model.baseline.policy_loss(mb).detach(), -c * term)


def test_model_loads_onto_a_different_number_of_envs(tmp_path):
    """A Q-Prop model saved with 2 envs loads onto 3 (e.g. the report's evaluation env): the saved
    transitions are regrouped into the new replay layout."""
    from pgbaselines import BaselinePPO
    from pgbaselines.envs import make_vec

    model = BaselinePPO("MlpPolicy", make_vec("pgbaselines/CarNav-v1", 2, seed=0), baseline="qprop",
                        n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(64)
    model.save(tmp_path / "q.zip")
    loaded = BaselinePPO.load(tmp_path / "q.zip", env=make_vec("pgbaselines/CarNav-v1", 3, seed=0))
    replay = loaded.baseline.replay
    assert replay.n_envs == 3 and replay.size() == 64 // 3
    saved = model.baseline.replay.observations[:32].reshape(-1, replay.observations.shape[-1])
    np.testing.assert_array_equal(replay.observations[: 64 // 3].reshape(-1, saved.shape[-1]), saved[:63])
