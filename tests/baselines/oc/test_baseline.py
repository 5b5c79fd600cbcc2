"""The ``oc`` baseline's advantages on a hand-made rollout, and its persistence."""

from __future__ import annotations

import numpy as np
import pytest

from pgbaselines.baselines import available_baselines, make_baseline
from pgbaselines.baselines.base import BaselineContext, Rollout, compute_gae
from pgbaselines.baselines.oc.fit import Features, ValueFunction
from pgbaselines.baselines.oc.pipeline import problem_and_key


def _value_function(obs_size: int = 13) -> ValueFunction:
    rng = np.random.default_rng(1)
    feats = Features("oc_state", (0, 1, 2), (False, False, True), obs_size)
    weights = [rng.normal(size=(8, 4)), rng.normal(size=8), rng.normal(size=(1, 8)), rng.normal(size=1)]
    norm = {"x_mean": np.zeros(4), "x_std": np.ones(4), "y_mean": np.array(100.0), "y_std": np.array(50.0)}
    return ValueFunction(feats, (8,), weights, norm, ("x", "y", "theta"))


def _rollout(n_steps: int = 5, n_envs: int = 2, lam: float = 0.9) -> Rollout:
    rng = np.random.default_rng(0)
    obs = rng.uniform(-3, 3, size=(n_steps, n_envs, 13)).astype(np.float32)
    starts = np.zeros((n_steps, n_envs), dtype=np.float32)
    starts[3, 1] = 1.0
    f = lambda *s: rng.normal(size=s).astype(np.float32)  # noqa: E731
    return Rollout(observations=obs, actions=f(n_steps, n_envs, 2), rewards=f(n_steps, n_envs) * 100,
                   episode_starts=starts, values=f(n_steps, n_envs), log_probs=f(n_steps, n_envs),
                   returns=f(n_steps, n_envs) * 100, critic_advantages=f(n_steps, n_envs),
                   last_observations=rng.uniform(-3, 3, size=(n_envs, 13)).astype(np.float32),
                   last_values=f(n_envs), last_dones=np.array([0.0, 1.0], dtype=np.float32), gamma=0.99,
                   gae_lambda=lam)


def _loaded(config: dict) -> object:
    b = make_baseline("oc", config)
    b.load_state_dict({"cache_key": "hand-made", "value": _value_function().state_dict()})
    return b


def test_registered():
    assert "oc" in available_baselines()
    assert available_baselines()["oc"].requires_task_spec


def test_default_is_the_authors_form():
    cfg = make_baseline("oc", {}).config
    assert (cfg.bootstrap, cfg.gae_lambda, cfg.truncation, cfg.require_acceptance) == ("oc", 0.95, "terminal", True)


def _with_truncation(r: Rollout, v_pi_final: float = 55.0) -> tuple[Rollout, np.ndarray, float]:
    """Env 0's episode is cut by the time limit at step 2 (the next step starts a new one); SB3
    has added γ V^π(final) to that reward."""
    starts = r.episode_starts.copy()
    starts[3, 0] = 1.0
    final = np.full(13, 0.5, dtype=np.float32)
    env_reward = -400.0
    rewards = r.rewards.copy()
    rewards[2, 0] = env_reward + r.gamma * v_pi_final
    from pgbaselines.baselines.base import TimeLimitEnd

    out = Rollout(**{**r.__dict__, "rewards": rewards, "episode_starts": starts,
                     "truncations": {(2, 0): TimeLimitEnd(final, env_reward)}})
    return out, final, env_reward


@pytest.mark.parametrize("truncation", ["terminal", "v_oc"])
def test_truncation_never_bootstraps_on_v_pi(truncation):
    r, final, env_reward = _with_truncation(_rollout())
    b, vf = _loaded({"truncation": truncation}), _value_function()
    v, vl = vf(r.observations).astype(np.float32), vf(r.last_observations).astype(np.float32)
    rewards = r.rewards.copy()
    # by hand: the env's −400, plus γ V_oc(final) only for "v_oc"; SB3's γ V^π(final) is gone
    rewards[2, 0] = env_reward + (r.gamma * float(vf(final[None])[0]) if truncation == "v_oc" else 0.0)
    expected = compute_gae(rewards, v, r.episode_starts, vl, r.last_dones, r.gamma, 0.95)
    np.testing.assert_allclose(b.advantages(r), expected, rtol=1e-5, atol=1e-3)
    # and the V^π bootstrap would have changed the answer (the test can fail)
    with_v_pi = compute_gae(r.rewards, v, r.episode_starts, vl, r.last_dones, r.gamma, 0.95)
    assert not np.allclose(with_v_pi, expected, atol=1.0)


def test_critic_bootstrap_is_returns_minus_v_oc():
    b, r = _loaded({"bootstrap": "critic"}), _rollout()
    v = _value_function()(r.observations)
    adv = b.advantages(r)
    assert adv.dtype == np.float32 and adv.shape == (5, 2)
    np.testing.assert_allclose(adv, r.returns - v, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("lam", [None, 1.0])
def test_oc_bootstrap_is_gae_with_v_oc(lam):
    b, r = _loaded({"bootstrap": "oc", "gae_lambda": lam}), _rollout()
    vf = _value_function()
    v, vl = vf(r.observations).astype(np.float32), vf(r.last_observations).astype(np.float32)
    expected = compute_gae(r.rewards, v, r.episode_starts, vl, r.last_dones, r.gamma,
                           r.gae_lambda if lam is None else lam)
    np.testing.assert_allclose(b.advantages(r), expected, rtol=1e-5, atol=1e-3)
    assert r.gae_lambda == 0.9  # the rollout itself is untouched


def test_state_dict_round_trip_skips_solving(car, tmp_path):
    cfg = {"n_starts": 4, "cache_dir": str(tmp_path)}
    b = _loaded(cfg)
    _, _, key = problem_and_key(car, b.config.value_config())
    b.cache_key = key
    state = b.state_dict()
    fresh = make_baseline("oc", cfg)
    fresh.load_state_dict(state)
    ctx = BaselineContext(None, None, None, car, 0.99, 0.95, 2, 5, 0, "cpu")  # type: ignore[arg-type]
    fresh.setup(ctx)  # same key as the loaded V_oc: no dataset is built
    assert not any(tmp_path.iterdir())
    r = _rollout()
    np.testing.assert_allclose(fresh.advantages(r), b.advantages(r))
    assert fresh.trial_info()["oc_cache_key"] == key
