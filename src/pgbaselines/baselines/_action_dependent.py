"""What the action-dependent control variates (``stein``, ``qprop``) share: a diagonal-Gaussian
policy over a Box action space, and one ``SeedGroup`` per method that computes it for K seeds at
once. Each method is written once, as that group: the vectorised engine runs it over the K seeds
of a cell, and a seed alone (the sb3 harness, the per-seed estimator check) runs it with K = 1
(``ActionDependentBaseline``'s hooks). Its corrected advantage is computed in
``fit_before_update`` (where the networks are fitted) and handed out by ``advantages``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution

from pgbaselines.baselines._nets import gaussian_params, network_parameters, unflatten
from pgbaselines.baselines.base import (
    FLOAT32_BYTES,
    Baseline,
    BaselineContext,
    MemoryRequest,
    Minibatch,
    Rollout,
    SeedGroup,
    SeedPolicies,
    SeedRollouts,
    StackedMinibatch,
)
from pgbaselines.core.config_tools import ConfigError


def check_gaussian_policy(name: str, ctx: BaselineContext) -> int:
    """Action dimension of a Box action space with SB3's state-independent diagonal Gaussian
    (not gSDE); a ``ConfigError`` otherwise."""
    if not isinstance(ctx.action_space, spaces.Box):
        raise ConfigError(f"baseline {name!r} needs a continuous (Box) action space, got {ctx.action_space}")
    if not isinstance(ctx.policy.action_dist, DiagGaussianDistribution):
        raise ConfigError(
            f"baseline {name!r} needs SB3's diagonal Gaussian policy (use_sde=False), "
            f"got {type(ctx.policy.action_dist).__name__}"
        )
    return int(np.prod(ctx.action_space.shape))


def policy_of_one_seed(ctx: BaselineContext) -> SeedPolicies:
    """``SeedPolicies`` of K = 1 over the seed's own SB3 policy (``ctx.policy``), no graph."""

    def distribution(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        with th.no_grad():
            mu, sigma = gaussian_params(ctx.policy.get_distribution(obs[0]))
        return mu.unsqueeze(0), sigma[:1]

    return SeedPolicies(distribution, ctx.device)


def one_seed_minibatch(mb: Minibatch, normalize_advantage: bool) -> StackedMinibatch:
    """A seed's ``Minibatch`` as the ``StackedMinibatch`` of K = 1 (the current Gaussian's μ and σ
    from ``mb.distribution``, with their graph)."""
    mean, std = gaussian_params(mb.distribution)
    one = lambda t: t.unsqueeze(0)  # noqa: E731
    per_sample = lambda t: t.reshape(1, -1)  # noqa: E731 - (B,) or (B, 1) → (1, B)
    indices = th.as_tensor(mb.indices, dtype=th.long, device=mb.observations.device)
    return StackedMinibatch(
        observations=one(mb.observations), actions=one(mb.actions), old_log_prob=per_sample(mb.old_log_prob),
        raw_advantages=per_sample(mb.raw_advantages), advantages=per_sample(mb.advantages),
        indices=per_sample(indices), log_prob=per_sample(mb.log_prob), ratio=per_sample(mb.ratio), mean=one(mean),
        log_std=std[:1].log(), clip_range=mb.clip_range, clipped_surrogate=mb.clipped_surrogate.reshape(1),
        normalize_advantage=normalize_advantage, epoch=mb.epoch, std=one(std))


class ActionDependentBaseline(Baseline):
    """A control variate φ(s, a) on a Gaussian policy whose method is its ``seed_group``: this
    seed's hooks run that group with K = 1 (built on first use from this instance, dropped when
    a state is restored), its state written back into this instance after every fit.
    A subclass's ``restore`` sets ``_group`` to None."""

    requires_continuous_actions = True

    def setup(self, ctx: BaselineContext) -> None:
        self.obs_dim = spaces.flatdim(ctx.observation_space)
        self.act_dim = check_gaussian_policy(self.name, ctx)
        self._group: SeedGroup | None = None
        super().setup(ctx)

    @classmethod
    def memory_per_seed(cls, config: Any, request: MemoryRequest) -> int:
        """Two networks of ``config.hidden_sizes`` (φ; or Q_w and its target Q′), each with its
        gradient and Adam moments, held per seed and again in the engine's stacked copy; and one
        rollout's activations of a full-batch fit (forward, backward and ∇_a, both hidden layers),
        with the stacked observations and actions."""
        act = 0 if getattr(config, "state_only", False) else request.act_dim
        params = network_parameters(request.obs_dim, act, config.hidden_sizes)
        networks = 2 * 2 * 4 * params
        activations = request.rollout_rows * (3 * 2 * sum(config.hidden_sizes) + request.obs_dim + request.act_dim)
        return FLOAT32_BYTES * (networks + activations)

    def _one_seed(self) -> SeedGroup:
        assert self.ctx is not None
        if self._group is None:
            group = self.seed_group([self], policy_of_one_seed(self.ctx))
            assert group is not None
            self._group = group
        return self._group

    def _one_rollout(self, rollout: Rollout) -> SeedRollouts:
        assert self.ctx is not None
        return SeedRollouts.of([rollout], self.ctx.device)

    def fit_before_update(self, rollout: Rollout) -> dict[str, float]:
        group = self._one_seed()
        (diagnostics,) = group.fit_before_update(self._one_rollout(rollout))
        group.sync()
        return diagnostics

    def advantages(self, rollout: Rollout) -> np.ndarray:
        (advantages,) = self._one_seed().advantages(self._one_rollout(rollout))
        return advantages

    def policy_loss(self, mb: Minibatch) -> th.Tensor:
        assert self.ctx is not None
        return self._one_seed().policy_loss(one_seed_minibatch(mb, self.ctx.normalize_advantage))[0]

    def fit_after_update(self, rollout: Rollout) -> dict[str, float]:
        group = self._one_seed()
        (diagnostics,) = group.fit_after_update(self._one_rollout(rollout))
        group.sync()
        return diagnostics


# ---- K seeds at once -----------------------------------------------------------------------------
def harness_scales(mb: StackedMinibatch) -> th.Tensor:
    """Per seed (K,), the std the harness divides the minibatch's advantages by (SB3:
    ``A.std() + 1e-8`` when ``normalize_advantage`` and the minibatch has > 1 sample; else 1). A
    correction term added to the clipped surrogate must be divided by it too, or the
    score-function half of the estimator (normalised) and its analytic half (not) no longer
    cancel in expectation."""
    if mb.normalize_advantage and mb.raw_advantages.shape[1] > 1:
        return mb.raw_advantages.std(dim=1) + 1e-8
    return th.ones(mb.raw_advantages.shape[0], device=mb.raw_advantages.device)


class ActionDependentSeedGroup(SeedGroup):
    """A ``SeedGroup`` of one config whose corrected advantages are computed in
    ``fit_before_update`` (``keep_advantages``) and handed out by ``advantages``."""

    name = ""
    _advantages: list[np.ndarray] | None = None

    def __init__(self, config: Any, configs: Sequence[Any], policies: SeedPolicies | None,
                 baselines: Sequence[Baseline] = ()) -> None:
        """``configs``: every seed's config, which must all be ``config``; ``baselines``: the
        seeds' instances when the group is theirs (``seed_group``), else empty."""
        if any(c != config for c in configs):
            raise ValueError(f"the seeds of a cell must share one {self.name} config")
        self.config = config
        self.baselines = list(baselines)
        self.policies = policies
        self.device = policies.device if policies is not None else th.device("cpu")

    def keep_advantages(self, corrected: th.Tensor, rollouts: SeedRollouts) -> None:
        """Keep each seed's (N,) corrected advantages as its (n_steps, n_envs) array."""
        self._advantages = [unflatten(corrected[i], r.n_steps, r.n_envs) for i, r in enumerate(rollouts)]

    def advantages(self, rollouts: SeedRollouts) -> list[np.ndarray]:
        if self._advantages is None:
            raise RuntimeError(f"{self.name}: advantages() called before fit_before_update()")
        return self._advantages
