"""Stein control variate: each estimator term by hand, fitting, harness training, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from pgbaselines import BaselinePPO
from pgbaselines.baselines import make_baseline
from pgbaselines.baselines._nets import StateActionMLP, action_gradient, gaussian_kl, gaussian_score
from pgbaselines.baselines.stein import (
    SteinConfig,
    SteinControlVariate,
    SteinGroup,
    minvar_objective,
    stein_reparam_term,
    stein_sample_gradients,
)
from pgbaselines.core.config_tools import ConfigError

TINY = dict(n_steps=32, batch_size=32, n_epochs=2, seed=3, device="cpu")


def random_net(obs_dim: int = 3, act_dim: int = 2, seed: int = 0) -> StateActionMLP:
    """A small φ with a non-zero output layer and a non-trivial output affine map."""
    th.manual_seed(seed)
    net = StateActionMLP(obs_dim, act_dim, (8, 6))
    th.nn.init.normal_(net.out.weight)
    net.set_output_stats(0.3, 2.0)
    return net.double()  # float64 so that hand formulas and autograd agree to tight tolerances


def hand_action_gradient(net: StateActionMLP, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """∇_a φ = s_out · W₂[:, h₁:]ᵀ (w₃ ⊙ 1[z₂ > 0]), z₂ = W₂ [ReLU(W₁ s + b₁), a] + b₂."""
    with th.no_grad():
        h1 = th.relu(obs @ net.layer1.weight.T + net.layer1.bias)
        z2 = th.cat([h1, actions], -1) @ net.layer2.weight.T + net.layer2.bias
        w_action = net.layer2.weight[:, h1.shape[1]:]  # (h2, act_dim)
        return net.out_std * ((z2 > 0) * net.out.weight[0]) @ w_action


def tiny_batch(n: int = 5, seed: int = 1):
    g = th.Generator().manual_seed(seed)
    obs = th.randn(n, 3, generator=g, dtype=th.float64)
    mu = th.randn(n, 2, generator=g, dtype=th.float64)
    sigma = th.rand(n, 2, generator=g, dtype=th.float64) + 0.3
    xi = th.randn(n, 2, generator=g, dtype=th.float64)
    adv = th.randn(n, generator=g, dtype=th.float64) * 3
    return obs, mu, sigma, xi, mu + sigma * xi, adv


def test_gaussian_score_matches_autograd():
    _, mu, sigma, _, actions, _ = tiny_batch()
    mu_leaf, var_leaf = mu.clone().requires_grad_(True), (sigma**2).clone().requires_grad_(True)
    log_prob = th.distributions.Normal(mu_leaf, var_leaf.sqrt()).log_prob(actions).sum()
    d_mu, d_var = th.autograd.grad(log_prob, [mu_leaf, var_leaf])
    score_mu, score_var = gaussian_score(actions, mu, sigma)
    th.testing.assert_close(score_mu, d_mu)
    th.testing.assert_close(score_var, d_var)


def test_gaussian_kl_matches_torch():
    _, mu, sigma, _, _, _ = tiny_batch()
    mu2, sigma2 = mu + 0.3, sigma * 1.2
    expected = th.distributions.kl_divergence(th.distributions.Normal(mu, sigma), th.distributions.Normal(mu2, sigma2))
    th.testing.assert_close(gaussian_kl(mu, sigma, mu2, sigma2), expected.sum(-1))


def test_action_gradient_by_hand():
    net = random_net()
    obs, _, _, _, actions, _ = tiny_batch()
    values, grad = action_gradient(net, obs, actions)
    th.testing.assert_close(grad, hand_action_gradient(net, obs, actions))
    th.testing.assert_close(values, net(obs, actions))


def test_reparam_term_gradient_is_grad_phi_times_da_dtheta():
    """θ = (W, b, log σ) of μ = W s + b, σ = exp(log σ): ∂a/∂W = ξ-free s, ∂a/∂b = 1, ∂a/∂log σ = σ ξ."""
    net = random_net()
    obs, _, _, xi, _, _ = tiny_batch()
    w = th.randn(2, 3, dtype=th.float64, requires_grad=True)
    b = th.randn(2, dtype=th.float64, requires_grad=True)
    log_std = th.tensor([-0.2, 0.4], dtype=th.float64, requires_grad=True)
    mu, sigma = obs @ w.T + b, log_std.exp().expand(obs.shape[0], 2)
    term = stein_reparam_term(net, obs, mu, sigma, xi).mean()
    g_w, g_b, g_ls = th.autograd.grad(term, [w, b, log_std])
    grad_phi = hand_action_gradient(net, obs, (mu + sigma * xi).detach())
    n = obs.shape[0]
    th.testing.assert_close(g_w, grad_phi.T @ obs / n)
    th.testing.assert_close(g_b, grad_phi.mean(0))
    th.testing.assert_close(g_ls, (grad_phi * sigma.detach() * xi).mean(0))
    stein_reparam_term(net, obs, obs @ w.T + b, log_std.exp().expand(obs.shape[0], 2), xi).mean().backward()
    assert all(p.grad is None for p in net.parameters())  # φ is frozen: no gradient reaches it


@pytest.mark.parametrize("extra", [False, True])
def test_sample_gradients_and_minvar_by_autograd(extra):
    """g_μ, g_σ² of the estimator log π(a|μ,σ²)(Â − φ(s,a)) + φ(s, μ + √σ² ξ̃), φ frozen."""
    net = random_net()
    obs, mu, sigma, xi, actions, adv = tiny_batch()
    xi_grad = th.randn_like(xi) if extra else xi
    mu_leaf, var_leaf = mu.clone().requires_grad_(True), (sigma**2).clone().requires_grad_(True)
    with th.no_grad():
        phi_sa = net(obs, actions)
    log_prob = th.distributions.Normal(mu_leaf, var_leaf.sqrt()).log_prob(actions).sum(-1)
    per_sample = log_prob * (adv - phi_sa) + stein_reparam_term(net, obs, mu_leaf, var_leaf.sqrt(), xi_grad)
    d_mu, d_var = th.autograd.grad(per_sample.sum(), [mu_leaf, var_leaf])  # samples are independent
    grad_phi = hand_action_gradient(net, obs, mu + sigma * xi_grad)
    g_mu, g_var = stein_sample_gradients(adv, phi_sa, grad_phi, xi, xi_grad, sigma)
    th.testing.assert_close(g_mu, d_mu)
    th.testing.assert_close(g_var, d_var)
    expected = ((d_mu - d_mu.mean(0)) ** 2).mean(0).sum() + ((d_var - d_var.mean(0)) ** 2).mean(0).sum()
    th.testing.assert_close(minvar_objective(g_mu, g_var), expected)


def one_seed_batch(group: SteinGroup, obs, actions, adv, mu, sigma):
    """The group's ``SteinBatch`` of one seed (K = 1) from (N, …) tensors."""
    return group.batch(obs[None], actions[None], adv[None], mu[None], sigma[None])


@pytest.mark.parametrize(
    "config",
    [SteinConfig(phi_steps=30), SteinConfig(objective="minvar", phi_steps=30),
     SteinConfig(objective="minvar", extra_sample=True, phi_steps=30), SteinConfig(state_only=True, phi_steps=30)],
)
def test_fit_lowers_its_objective(config):
    g = th.Generator().manual_seed(0)
    obs, actions = th.randn(64, 3, generator=g), th.randn(64, 2, generator=g)
    adv = 5 * actions[:, 0] - obs[:, 1] ** 2 + 10.0
    group = SteinGroup([SteinControlVariate(config, 3, 2, seed=0)])
    batch = one_seed_batch(group, obs, actions, adv, th.zeros(64, 2), th.ones(64, 2))
    (out,) = group.fit(batch)
    assert out["phi_loss_after"] < out["phi_loss_before"]
    corrected, phi_sa = group.corrected(batch)
    th.testing.assert_close(corrected[0], adv - phi_sa[0])


def test_config_is_strict():
    with pytest.raises(ConfigError, match=r"unknown key 'baseline\.stein\.phi_step'"):
        make_baseline("stein", {"phi_step": 3})
    with pytest.raises(ConfigError, match="objective"):
        make_baseline("stein", {"objective": "mse"})
    with pytest.raises(ConfigError, match="phi_steps must be >= 0"):
        make_baseline("stein", {"phi_steps": -1})


def _model(env=None, **kwargs):
    env = env if env is not None else make_vec_env("Pendulum-v1", n_envs=2, seed=3)
    return BaselinePPO("MlpPolicy", env, baseline="stein", baseline_kwargs={"phi_steps": 5, **kwargs}, **TINY)


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"objective": "minvar", "unbiased": True, "extra_sample": True}, {"loss_form": "reference", "kl_coef": 0.5},
     {"state_only": True}],
)
def test_trains_on_pendulum_with_diagnostics(kwargs):
    model = _model(**kwargs)
    model.learn(128)  # 2 iterations
    metrics = model.last_iteration_metrics
    for key in ("phi_loss_before", "phi_loss_after", "cov_adv_phi", "corr_adv_phi", "var_ratio"):
        assert np.isfinite(metrics[f"baseline/{key}"]), key
    assert np.isfinite(metrics["pg/variance"])


def test_unfitted_unbiased_phi_leaves_the_first_iteration_identical_to_vpi():
    """With ``unbiased`` the first batch is corrected by the unfitted φ ≡ 0 (zero output layer),
    and the networks are seeded off torch's global RNG: PPO's first update is vpi's, bit for bit."""
    vpi = BaselinePPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=2, seed=3), baseline="vpi", **TINY)
    vpi.learn(64)  # build and learn in turn: the seed is applied at construction
    stein = _model(unbiased=True)
    stein.learn(64)
    for (name, a), b in zip(vpi.policy.state_dict().items(), stein.policy.state_dict().values(), strict=True):
        assert th.equal(a, b), name
    assert stein.last_iteration_metrics["baseline/phi_loss_after"] < stein.last_iteration_metrics[
        "baseline/phi_loss_before"]


@pytest.mark.parametrize("kwargs", [{}, {"extra_sample": True, "objective": "minvar"}])
def test_save_load_resumes_identically(tmp_path, kwargs):
    model = _model(**kwargs)
    model.learn(64)
    model.save(tmp_path / "stein.zip")
    loaded = BaselinePPO.load(tmp_path / "stein.zip", env=make_vec_env("Pendulum-v1", n_envs=2, seed=3))
    a, b = model.baseline.cv, loaded.baseline.cv
    for (name, x), y in zip(a.phi.state_dict().items(), b.phi.state_dict().values(), strict=True):
        assert th.equal(x, y), name
    assert th.equal(a.generator.get_state(), b.generator.get_state())
    for m in (model, loaded):  # continue both from the same env state and RNG
        m.set_env(make_vec_env("Pendulum-v1", n_envs=2, seed=11))
        m.set_random_seed(11)
        m.learn(64, reset_num_timesteps=True)
    for (name, x), y in zip(a.phi.state_dict().items(), b.phi.state_dict().values(), strict=True):
        assert th.equal(x, y), name
    for (name, x), y in zip(model.policy.state_dict().items(), loaded.policy.state_dict().values(), strict=True):
        assert th.equal(x, y), name


def _minibatch(model, n: int = 16):
    """A Minibatch over the first ``n`` samples of the last rollout, under the current policy."""
    from pgbaselines.baselines import Minibatch

    buf = model.rollout_buffer  # flattened by the last train()
    idx = np.arange(n)
    obs = th.as_tensor(buf.observations[idx])
    actions = th.as_tensor(buf.actions[idx])
    dist = model.policy.get_distribution(obs)
    log_prob = dist.log_prob(actions)
    old = th.as_tensor(buf.log_probs[idx]).flatten()  # (B,), as the harness's minibatch holds them
    raw = th.as_tensor(buf.advantages[idx]).flatten()
    return Minibatch(obs, actions, old, raw, (raw - raw.mean()) / (raw.std() + 1e-8), idx, log_prob,
                     th.exp(log_prob - old), dist, 0.2, th.tensor(0.0), model.policy, 0)


@pytest.mark.parametrize("loss_form", ["clipped", "reference"])
def test_policy_loss_adds_the_scaled_reparameterised_term(loss_form):
    model = _model(loss_form=loss_form, kl_coef=0.7)
    model.learn(64)
    mb = _minibatch(model)
    baseline = model.baseline
    mu, sigma = mb.distribution.distribution.mean, mb.distribution.distribution.stddev
    b = baseline._batch  # the K = 1 group's: (1, N, …)
    with th.no_grad():
        phi = baseline.cv.scale * baseline.cv.phi(mb.observations, mu + sigma * b.xi[0, mb.indices])  # in Â's units
        term = phi.mean() / (mb.raw_advantages.std() + 1e-8)
        expected = mb.clipped_surrogate - term
        if loss_form == "reference":
            kl = th.distributions.kl_divergence(
                th.distributions.Normal(b.mu[0, mb.indices], b.sigma[0, mb.indices]),
                th.distributions.Normal(mu, sigma)).sum(-1).mean()
            expected = -(mb.ratio * mb.advantages).mean() - term + 0.7 * kl
    th.testing.assert_close(baseline.policy_loss(mb).detach(), expected)


def _shrinking_advantages(scale: float, seed: int) -> tuple[th.Tensor, ...]:
    """A batch whose Â = scale · (a structured action effect + noise), as a sparse task's
    advantages keep their shape but shrink once the policy is consistent."""
    g = th.Generator().manual_seed(seed)
    obs = th.randn(512, 3, generator=g)
    mu = th.zeros(512, 2)
    sigma = th.full((512, 2), 0.5)
    actions = mu + sigma * th.randn(512, 2, generator=g)
    adv = scale * (2.0 * actions[:, 0] - actions[:, 1] * obs[:, 0] + 0.3 * th.randn(512, generator=g))
    return obs, actions, adv, mu, sigma


@pytest.mark.parametrize("target_scale", ["batch", "popart"])
def test_phi_fitted_on_large_advantages_corrects_small_ones_after_a_short_refit(target_scale):
    """``unbiased`` corrects batch t + 1 with the φ fitted on batch t. With ``batch`` units φ
    carries the advantage's shape and a fit stores the fitted batch's std, so after a few steps
    on a 30× smaller batch Var(Â − φ)/Var(Â) on the next small batch is what it was on a large
    one; ``popart`` keeps φ in raw units and the same few steps leave it overcorrecting (the
    QuadTrap failure)."""
    group = SteinGroup([SteinControlVariate(SteinConfig(target_scale=target_scale), 3, 2, seed=0)])
    group.fit(one_seed_batch(group, *_shrinking_advantages(100.0, seed=1)), steps=300)
    large_batch = one_seed_batch(group, *_shrinking_advantages(100.0, seed=2))
    large = float(group.corrected(large_batch)[0].var() / large_batch.adv.var())
    group.fit(one_seed_batch(group, *_shrinking_advantages(100.0 / 30, seed=3)), steps=5)
    small_batch = one_seed_batch(group, *_shrinking_advantages(100.0 / 30, seed=2))
    small = float(group.corrected(small_batch)[0].var() / small_batch.adv.var())
    assert large < 0.5, large  # φ learned the action effect
    if target_scale == "batch":
        assert small == pytest.approx(large, rel=0.3), (large, small)
    else:
        assert small > 10.0, (large, small)


def test_the_scale_comes_from_the_fit_not_from_the_corrected_batch():
    """s φ(s, a) with s the std of the Â φ was fitted to, stored with φ: correcting a batch
    whose Â changed elsewhere leaves every other sample's φ as it was, in Â − φ and in the
    reparameterised term alike (with the corrected batch's own std it would not be a function
    of (s, a) alone, and (1) would be biased)."""
    cv = SteinControlVariate(SteinConfig(unbiased=True), 3, 2, seed=0)
    th.nn.init.normal_(cv.phi.out.weight)
    assert cv.scale == 1.0  # before any fit
    group = SteinGroup([cv])
    obs, actions, adv, mu, sigma = _shrinking_advantages(7.0, seed=3)
    group.fit(one_seed_batch(group, obs, actions, adv, mu, sigma), steps=0)
    group.sync()
    assert cv.scale == pytest.approx(float(adv.std()))
    with th.no_grad():
        raw = cv.phi(obs, actions)
    other_adv = adv.clone()
    other_adv[0] += 500.0  # the corrected batch's std changes, sample 0's Â only
    for a in (adv, other_adv):
        batch = one_seed_batch(group, obs, actions, a, mu, sigma)
        corrected, phi_sa = group.corrected(batch)
        th.testing.assert_close(phi_sa[0], cv.scale * raw)
        th.testing.assert_close(corrected[0], a - cv.scale * raw)
        th.testing.assert_close(group.reparam_term(obs[None], mu[None], sigma[None], batch.xi, batch)[0],
                                cv.scale * raw)
    restored = SteinControlVariate(SteinConfig(unbiased=True), 3, 2, seed=1)
    restored.load_state_dict(cv.state_dict())
    assert restored.scale == cv.scale


def test_the_scale_version_is_in_the_digest_of_the_configs_it_changes():
    from pgbaselines.core.config_tools import config_to_dict

    assert "phi_scale_version" not in config_to_dict(SteinConfig())  # the default's numbers are unchanged
    assert "phi_scale_version" not in config_to_dict(SteinConfig(unbiased=True, target_scale="popart"))
    assert config_to_dict(SteinConfig(unbiased=True))["phi_scale_version"] == 2
    with pytest.raises(ConfigError, match="phi_scale_version must be 2"):
        make_baseline("stein", {"phi_scale_version": 1})
