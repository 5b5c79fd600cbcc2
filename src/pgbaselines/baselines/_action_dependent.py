"""What the action-dependent control variates (``stein``, ``qprop``) share in the harness: a
diagonal-Gaussian policy over a Box action space, and an advantage computed once per iteration
in ``fit_before_update`` (where their networks are fitted) and handed out by ``advantages`` —
per seed (``ActionDependentBaseline``) and for K seeds at once (``ActionDependentSeedGroup``)."""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution

from pgbaselines.baselines._nets import flat_tensor, network_parameters, unflatten
from pgbaselines.baselines.base import (
    FLOAT32_BYTES,
    Baseline,
    BaselineContext,
    MemoryRequest,
    Rollout,
    SeedGroup,
    SeedPolicies,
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


class ActionDependentBaseline(Baseline):
    """A control variate φ(s, a) on a Gaussian policy: ``build`` gets the dimensions, and the
    corrected advantage of each iteration comes from ``corrected_advantages``."""

    requires_continuous_actions = True

    def setup(self, ctx: BaselineContext) -> None:
        self.obs_dim = spaces.flatdim(ctx.observation_space)
        self.act_dim = check_gaussian_policy(self.name, ctx)
        self._advantages: np.ndarray | None = None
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

    @abstractmethod
    def corrected_advantages(self, rollout: Rollout) -> tuple[np.ndarray, dict[str, float]]:
        """Fit on the fresh batch as the method says and return (advantages (n_steps, n_envs),
        diagnostics)."""

    def fit_before_update(self, rollout: Rollout) -> dict[str, float]:
        self._advantages, diagnostics = self.corrected_advantages(rollout)
        return diagnostics

    def advantages(self, rollout: Rollout) -> np.ndarray:
        if self._advantages is None:
            raise RuntimeError(f"{self.name}: advantages() called before fit_before_update()")
        return self._advantages


# ---- K seeds at once (the vectorised engine) ----------------------------------------------------
def stacked_rollout(rollouts: Sequence[Rollout], device: th.device) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """(observations (K, N, obs_dim), actions (K, N, act_dim), Â (K, N)) in flat sample order."""
    obs = th.stack([flat_tensor(r.observations, device) for r in rollouts])
    actions = th.stack([flat_tensor(r.actions, device) for r in rollouts])
    adv = th.stack([flat_tensor(r.critic_advantages, device, feature_dims=0) for r in rollouts])
    return obs, actions, adv


def harness_scales(mb: StackedMinibatch) -> th.Tensor:
    """Per seed, the std the harness divides the minibatch's advantages by
    (``_nets.harness_advantage_scale``)."""
    if mb.normalize_advantage and mb.raw_advantages.shape[1] > 1:
        return mb.raw_advantages.std(dim=1) + 1e-8
    return th.ones(mb.raw_advantages.shape[0], device=mb.raw_advantages.device)


class ActionDependentSeedGroup(SeedGroup):
    """A ``SeedGroup`` whose corrected advantages are computed in ``fit_before_update``
    (``keep_advantages``) and handed out by ``advantages``."""

    name = ""
    _advantages: list[np.ndarray] | None = None

    def __init__(self, baselines: Sequence[Baseline], policies: SeedPolicies) -> None:
        """``baselines``: the seeds' instances of one baseline class, sharing one config."""
        self.baselines: list[Any] = list(baselines)
        self.config = self.baselines[0].config
        if any(b.config != self.config for b in self.baselines):
            raise ValueError(f"the seeds of a cell must share one {self.name} config")
        self.policies = policies
        self.device = policies.device

    def keep_advantages(self, corrected: th.Tensor, rollouts: Sequence[Rollout]) -> None:
        """Keep each seed's (N,) corrected advantages as its (n_steps, n_envs) array."""
        self._advantages = [unflatten(corrected[i], r.n_steps, r.n_envs) for i, r in enumerate(rollouts)]

    def advantages(self, rollouts: Sequence[Rollout]) -> list[np.ndarray]:
        if self._advantages is None:
            raise RuntimeError(f"{self.name}: advantages() called before fit_before_update()")
        return self._advantages
