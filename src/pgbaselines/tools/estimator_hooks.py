"""The estimator check's driver of a baseline's real hooks (``baselines.estimators``): per seed,
as ``BaselinePPO`` calls them, and K batches at once through the class's ``seed_group``, as the
vectorised engine calls it.

A batch of N one-step episodes is one rollout step of N env copies (n_steps = 1, n_envs = N); the
separate warm-up sample is ``fit_samples / N`` such steps: every episode ends, its final
observation its own state (``Rollout.final_observations``, what Q-Prop's replay reads). A
plug-in's rollout callbacks get each step's locals as SB3's ``collect_rollouts`` hands them
over: the unclipped action, the reward, ``dones`` all true and the reset observation. The
policy is SB3's ``ActorCriticPolicy`` with no hidden layer, so μ = W s + b is its ``action_net``
and θ = (W, b, log σ) its parameters; the minibatch is the whole batch with PPO's ratio at 1 and
no advantage normalisation, and a batch's estimate is −∇_θ of the hook's ``policy_loss``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from pgbaselines.baselines import (
    Baseline,
    BaselineContext,
    Minibatch,
    Rollout,
    SeedPolicies,
    SeedRollouts,
    StackedMinibatch,
)
from pgbaselines.baselines.base import checked_advantages
from pgbaselines.baselines.estimators import EstimatorCase
from pgbaselines.tools.estimator_problems import W0, Problem

CLIP_RANGE = 0.2  # PPO's ε; at ratio 1 the clipped surrogate's gradient is the unclipped one


@dataclass
class Draws:
    """Samples in flat order: s (n, 2), a unclipped (n, 2), r (n,), V̂(s) (n,), Â = r − V̂ (n,)."""

    s: np.ndarray
    a: np.ndarray
    r: np.ndarray
    v_hat: np.ndarray

    @property
    def adv(self) -> np.ndarray:
        return self.r - self.v_hat

    def part(self, start: int, stop: int) -> Draws:
        return Draws(self.s[start:stop], self.a[start:stop], self.r[start:stop], self.v_hat[start:stop])


def draw(problem: Problem, rng: np.random.Generator, n: int, v_hat: Callable[[np.ndarray], np.ndarray]) -> Draws:
    s = rng.standard_normal((n, 2))
    a = problem.mean(s) + problem.sigma * rng.standard_normal((n, 2))
    return Draws(s, a, problem.reward(s, a, rng), v_hat(s))


def _spaces(problem: Problem) -> tuple[spaces.Box, spaces.Box]:
    bound = 1.0 if problem.bounded else np.inf
    return (spaces.Box(-np.inf, np.inf, (2,), np.float32), spaces.Box(-bound, bound, (2,), np.float32))


def make_policy(problem: Problem) -> ActorCriticPolicy:
    """SB3's Gaussian policy with μ = W s + b (no hidden layer) at θ_old."""
    obs_space, act_space = _spaces(problem)
    with th.random.fork_rng(devices=[]):
        policy = ActorCriticPolicy(obs_space, act_space, lambda _: 0.0, net_arch={"pi": [], "vf": []})
    with th.no_grad():
        policy.action_net.weight.copy_(th.as_tensor(W0))
        policy.action_net.bias.copy_(th.as_tensor(problem.bias))
        policy.log_std.copy_(th.as_tensor(np.log(problem.sigma)))
    return policy


def _grid(x: np.ndarray, n_envs: int) -> np.ndarray:
    """Flat samples (n, ...) → (n_steps, n_envs, ...), so that ``Rollout.flatten`` gives them back."""
    return np.ascontiguousarray(x.reshape(n_envs, -1, *x.shape[1:]).swapaxes(0, 1)).astype(np.float32)


def make_rollout(d: Draws, n_envs: int, log_prob: np.ndarray) -> Rollout:
    grid = lambda x: _grid(np.asarray(x), n_envs)  # noqa: E731
    steps = len(d.r) // n_envs
    return Rollout(observations=grid(d.s), actions=grid(d.a), rewards=grid(d.r),
                   episode_starts=np.ones((steps, n_envs), np.float32), values=grid(d.v_hat),
                   log_probs=grid(log_prob), returns=grid(d.r), critic_advantages=grid(d.adv),
                   last_observations=np.zeros((n_envs, 2), np.float32), last_values=np.zeros(n_envs, np.float32),
                   last_dones=np.ones(n_envs, bool), gamma=0.99, gae_lambda=1.0,
                   final_observations={(i, j): o for i, row in enumerate(grid(d.s)) for j, o in enumerate(row)})


def feed_callbacks(baseline: Baseline, rollout: Rollout, state: SimpleNamespace) -> None:
    """Each rollout step to the baseline's callbacks, as SB3's ``collect_rollouts`` does."""
    callbacks = state.callbacks
    for step in range(rollout.n_steps):
        obs = rollout.observations[step]
        state.model._last_obs = obs
        state.model.num_timesteps += rollout.n_envs
        local = {"actions": rollout.actions[step], "rewards": rollout.rewards[step],
                 "dones": np.ones(rollout.n_envs, bool), "new_obs": obs.copy(),
                 "infos": [{"terminal_observation": o} for o in obs]}
        for callback in callbacks:
            callback.update_locals(local)
            callback.on_step()


class HookDriver:
    """One case of one baseline class on one problem: warm-up, then the batches' estimates."""

    def __init__(self, cls: type[Baseline], case: EstimatorCase, problem: Problem, batch_size: int, seed: int):
        self.cls, self.case, self.problem, self.n = cls, case, problem, batch_size
        self.policy = make_policy(problem)
        obs_space, act_space = _spaces(problem)
        self.ctx = BaselineContext(obs_space, act_space, self.policy, None, 0.99, 1.0, batch_size, 1, seed,
                                   th.device("cpu"), normalize_advantage=False)
        self.warm_state: dict[str, Any] | None = None

    def _log_prob(self, d: Draws) -> np.ndarray:
        normal = th.distributions.Normal(th.as_tensor(self.problem.mean(d.s)), th.as_tensor(self.problem.sigma))
        return normal.log_prob(th.as_tensor(d.a)).sum(-1).numpy()

    def _instance(self, config: Any) -> tuple[Baseline, SimpleNamespace]:
        baseline = self.cls(config)
        baseline.setup(self.ctx)
        state = SimpleNamespace(model=SimpleNamespace(_last_obs=None, num_timesteps=0), callbacks=baseline.callbacks())
        for callback in state.callbacks:
            callback.init_callback(state.model)
        return baseline, state

    def warm_up(self, fit: Draws) -> None:
        """The warm config's fits on the separate sample: its before- and after-update hooks once."""
        baseline, state = self._instance(self.case.config if self.case.warm_config is None else self.case.warm_config)
        rollout = make_rollout(fit, self.n, self._log_prob(fit))
        feed_callbacks(baseline, rollout, state)
        baseline.fit_before_update(rollout)
        baseline.advantages(rollout)
        baseline.fit_after_update(rollout)
        self.warm_state = copy.deepcopy(baseline.state_dict())

    def _start(self, baseline: Baseline, d: Draws, state: SimpleNamespace, first: bool) -> Rollout:
        if first or self.case.fits_on_batch:  # else the hooks leave the state as it is
            baseline.load_state_dict(copy.deepcopy(self.warm_state))
        rollout = make_rollout(d, self.n, self._log_prob(d))
        feed_callbacks(baseline, rollout, state)
        return rollout

    def per_seed(self, batches: Sequence[Draws]) -> np.ndarray:
        """(B, 8) estimates through the per-seed hooks."""
        baseline, state = self._instance(self.case.config)
        params = [self.policy.action_net.weight, self.policy.action_net.bias, self.policy.log_std]
        out = np.empty((len(batches), 8))
        for k, d in enumerate(batches):
            rollout = self._start(baseline, d, state, k == 0)
            baseline.fit_before_update(rollout)
            adv = th.as_tensor(Rollout.flatten(checked_advantages(self.case.name, baseline.advantages(rollout),
                                                                  (1, self.n))))
            obs, actions = th.as_tensor(d.s, dtype=th.float32), th.as_tensor(d.a, dtype=th.float32)
            dist = self.policy.get_distribution(obs)
            log_prob = dist.log_prob(actions)
            ratio = th.exp(log_prob - log_prob.detach())
            surrogate = -th.min(adv * ratio, adv * th.clamp(ratio, 1 - CLIP_RANGE, 1 + CLIP_RANGE)).mean()
            mb = Minibatch(obs, actions, log_prob.detach(), adv, adv, np.arange(self.n), log_prob, ratio, dist,
                           CLIP_RANGE, surrogate, self.policy, 0)
            grads = th.autograd.grad(-baseline.policy_loss(mb), params)
            out[k] = th.cat([g.flatten() for g in grads]).double().numpy()
        return out

    def batched(self, batches: Sequence[Draws], chunk: int) -> np.ndarray | None:
        """(B, 8) estimates through the class's ``seed_group``, ``chunk`` batches (seeds) per
        group; None when the class has no group of its own (the default one calls the per-seed
        hooks). A case that does not fit on the batch keeps one group for all chunks."""
        if not self.cls.has_own_seed_group():
            return None
        out = np.empty((len(batches), 8))
        pairs = [self._instance(self.case.config) for _ in range(min(chunk, len(batches)))]
        group = None
        for start in range(0, len(batches), chunk):
            part = batches[start:start + chunk]
            rollouts = [self._start(b, d, s, start == 0) for (b, s), d in zip(pairs, part, strict=False)]
            if group is None or self.case.fits_on_batch or len(part) < len(pairs):
                group = self.cls.seed_group([b for b, _ in pairs[:len(part)]], self._policies())
            out[start:start + len(part)] = self._group_gradients(group, part, rollouts)
        return out

    def _policies(self) -> SeedPolicies:
        w = th.as_tensor(W0, dtype=th.float32)
        b = th.as_tensor(self.problem.bias, dtype=th.float32)
        sigma = th.as_tensor(self.problem.sigma, dtype=th.float32)

        def distribution(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
            return obs @ w.T + b, sigma.expand(obs.shape[0], -1)

        return SeedPolicies(distribution, th.device("cpu"))

    def _group_gradients(self, group: Any, part: Sequence[Draws], rollouts: Sequence[Rollout]) -> np.ndarray:
        seeds = SeedRollouts.of(rollouts)
        group.fit_before_update(seeds)
        adv = th.stack([th.as_tensor(Rollout.flatten(checked_advantages(self.case.name, a, (1, self.n))))
                        for a in group.advantages(seeds)])
        k = len(part)
        w = th.as_tensor(W0, dtype=th.float32).repeat(k, 1, 1).requires_grad_(True)
        b = th.as_tensor(self.problem.bias, dtype=th.float32).repeat(k, 1).requires_grad_(True)
        log_std = th.as_tensor(np.log(self.problem.sigma), dtype=th.float32).repeat(k, 1).requires_grad_(True)
        obs = th.stack([th.as_tensor(d.s, dtype=th.float32) for d in part])
        actions = th.stack([th.as_tensor(d.a, dtype=th.float32) for d in part])
        mean = th.einsum("knd,kad->kna", obs, w) + b.unsqueeze(1)
        log_prob = th.distributions.Normal(mean, log_std.exp().unsqueeze(1)).log_prob(actions).sum(-1)
        ratio = th.exp(log_prob - log_prob.detach())
        surrogate = -th.min(adv * ratio, adv * th.clamp(ratio, 1 - CLIP_RANGE, 1 + CLIP_RANGE)).mean(dim=1)
        indices = th.arange(self.n).repeat(k, 1)
        mb = StackedMinibatch(obs, actions, log_prob.detach(), adv, adv, indices, log_prob, ratio, mean, log_std,
                              CLIP_RANGE, surrogate, False, 0)
        grads = th.autograd.grad(-group.policy_loss(mb).sum(), [w, b, log_std])
        return th.cat([g.reshape(k, -1) for g in grads], dim=1).double().numpy()
