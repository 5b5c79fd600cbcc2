"""What the harness hands a baseline: the filled rollout (``Rollout``), each PPO minibatch
(``Minibatch``) and GAE computed exactly as stable-baselines3 computes it (``compute_gae``).

Arrays are shaped (n_steps, n_envs, ...) as SB3's ``RolloutBuffer`` stores them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th

if TYPE_CHECKING:
    from stable_baselines3.common.buffers import RolloutBuffer
    from stable_baselines3.common.distributions import Distribution
    from stable_baselines3.common.policies import ActorCriticPolicy


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    last_dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> np.ndarray:
    """GAE(γ, λ) advantages for arrays shaped (n_steps, n_envs), exactly as SB3's
    ``RolloutBuffer.compute_returns_and_advantage`` computes them (same order of operations, so
    with the critic's values it reproduces SB3's advantages bit for bit in float32)."""
    n_steps = rewards.shape[0]
    advantages = np.zeros_like(rewards, dtype=np.float32)
    last_gae_lam = 0
    for step in reversed(range(n_steps)):
        if step == n_steps - 1:
            next_non_terminal = 1.0 - last_dones.astype(np.float32)
            next_values = last_values
        else:
            next_non_terminal = 1.0 - episode_starts[step + 1]
            next_values = values[step + 1]
        delta = rewards[step] + gamma * next_values * next_non_terminal - values[step]
        last_gae_lam = delta + gamma * gae_lambda * next_non_terminal * last_gae_lam
        advantages[step] = last_gae_lam
    return advantages


@dataclass(frozen=True)
class TimeLimitEnd:
    """An episode cut by the time limit: its true final observation and the env's reward of
    that step (before SB3's bootstrap)."""

    observation: np.ndarray
    reward: float


@dataclass
class Rollout:
    """One filled rollout, arrays shaped (n_steps, n_envs, ...).

    ``actions`` are the unclipped actions sampled from the policy (what SB3 stores);
    ``returns`` are the TD(λ) returns G^λ = GAE(V^π) + V^π the critic is trained on, and
    ``critic_advantages`` the GAE advantages of the critic (the ``vpi`` advantage).
    ``last_observations`` / ``last_values`` / ``last_dones`` describe the state after the last
    step (for bootstrapping). ``rewards`` are SB3's: at a time-limit truncation SB3 has already
    added γ V^π(terminal observation) to the reward (``OnPolicyAlgorithm.collect_rollouts`` does
    so whenever ``info["TimeLimit.truncated"]`` is set). ``truncations[(step, env)]``
    holds, for every episode cut by the time limit, its true final observation and the env's own
    reward of that step, so a baseline can bootstrap there with its own value or not at all
    (``rewards_at_truncation``). ``final_observations[(step, env)]`` is the true final
    observation (SB3's ``terminal_observation``) of every episode that ended at that step, by
    the time limit or not (the next state of that transition). ``episode_ends[(step, env)]`` is
    the outcome label (goal, trap, collision, timeout; ``envs.outcomes``) of each episode that
    ended at that step, for the value-against-return diagnostics
    (``harness.metrics.value_return_gaps``).
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    episode_starts: np.ndarray
    values: np.ndarray
    log_probs: np.ndarray
    returns: np.ndarray
    critic_advantages: np.ndarray
    last_observations: np.ndarray
    last_values: np.ndarray
    last_dones: np.ndarray
    gamma: float
    gae_lambda: float
    buffer: RolloutBuffer | None = None
    truncations: Mapping[tuple[int, int], TimeLimitEnd] = field(default_factory=dict)
    episode_ends: Mapping[tuple[int, int], str] = field(default_factory=dict)
    final_observations: Mapping[tuple[int, int], np.ndarray] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def n_envs(self) -> int:
        return int(self.rewards.shape[1])

    def gae(self, values: np.ndarray, last_values: np.ndarray, rewards: np.ndarray | None = None) -> np.ndarray:
        """GAE of this rollout with another value function (e.g. V_oc) in place of V^π;
        ``rewards`` replaces SB3's (e.g. ``rewards_at_truncation``)."""
        r = self.rewards if rewards is None else rewards
        return compute_gae(r, values, self.episode_starts, last_values, self.last_dones, self.gamma, self.gae_lambda)

    def rewards_at_truncation(self, value: Callable[[np.ndarray], np.ndarray] | None) -> np.ndarray:
        """SB3's rewards with its γ V^π bootstrap at time-limit truncations replaced:
        by γ ``value``(final observation), or by nothing (``value=None``: the truncation is
        terminal, as in the OC authors' code)."""
        out = np.array(self.rewards, dtype=np.float32, copy=True)
        if not self.truncations:
            return out
        keys = list(self.truncations)
        extra = np.zeros(len(keys), dtype=np.float32)
        if value is not None:
            finals = np.stack([self.truncations[k].observation for k in keys])
            extra = self.gamma * np.asarray(value(finals), dtype=np.float32).reshape(-1)
        for (step, env), add in zip(keys, extra, strict=True):
            out[step, env] = np.float32(self.truncations[(step, env)].reward) + add
        return out

    @staticmethod
    def flatten(array: np.ndarray) -> np.ndarray:
        """(n_steps, n_envs, ...) → (n_envs * n_steps, ...) in the order of the buffer's samples
        (SB3's ``swap_and_flatten``), so that ``Minibatch.indices`` index the result."""
        a = np.asarray(array)
        return a.swapaxes(0, 1).reshape(a.shape[0] * a.shape[1], *a.shape[2:])


@dataclass
class Minibatch:
    """One PPO minibatch as the harness has evaluated it under the current policy.

    ``indices`` index the flattened rollout (``Rollout.flatten``), so a baseline can look up
    per-sample quantities it computed at ``advantages`` time (Stein's ξ, Q-Prop's η).
    ``advantages`` are the minibatch advantages after PPO's normalisation (if enabled),
    ``raw_advantages`` before it. ``clipped_surrogate`` is SB3's loss
    −mean(min(r·A, clip(r)·A)), computed with exactly SB3's operations. ``distribution`` is an SB3
    ``DiagGaussianDistribution`` (or the policy's own distribution) whose graph reaches the
    weights being trained, under both engines.
    """

    observations: th.Tensor
    actions: th.Tensor
    old_log_prob: th.Tensor
    raw_advantages: th.Tensor
    advantages: th.Tensor
    indices: np.ndarray
    log_prob: th.Tensor
    ratio: th.Tensor
    distribution: Distribution
    clip_range: float
    clipped_surrogate: th.Tensor
    # the seed's SB3 policy (under the vectorised engine: its weights as of the iteration's start;
    # the current policy of the minibatch is ``distribution``)
    policy: ActorCriticPolicy
    epoch: int


# ---- the batched form of K seeds (the vectorised engine) -------------------------------------------
@dataclass
class StackedMinibatch:
    """One PPO minibatch of every seed of a cell, tensors (K, B, …) (``Minibatch``'s fields,
    stacked). ``mean`` (K, B, act_dim) and ``log_std`` (K, act_dim) are the current Gaussian
    policies' parameters with their graph to the weights being trained (``std``, (K, B, act_dim):
    σ as the caller has it, or None: exp(``log_std``)); ``clipped_surrogate`` (K,) is each
    seed's SB3 loss."""

    observations: th.Tensor
    actions: th.Tensor
    old_log_prob: th.Tensor
    raw_advantages: th.Tensor
    advantages: th.Tensor
    indices: th.Tensor
    log_prob: th.Tensor
    ratio: th.Tensor
    mean: th.Tensor
    log_std: th.Tensor
    clip_range: float
    clipped_surrogate: th.Tensor
    normalize_advantage: bool
    epoch: int
    std: th.Tensor | None = None

    def sigma(self) -> th.Tensor:
        """σ of the current policies, (K, B, act_dim), with its graph."""
        if self.std is not None:
            return self.std
        return self.log_std.exp().unsqueeze(1).expand_as(self.mean)


def seed_major(array: np.ndarray, k: int) -> np.ndarray:
    """(n_steps, K · n_envs, ...), seed k's env copies the k-th block of columns, → (K, N, ...)
    with N = n_envs · n_steps in the order of each seed's buffer samples (``Rollout.flatten`` of
    each seed's columns, stacked)."""
    a = np.asarray(array)
    n_steps, copies = a.shape[:2]
    n_envs = copies // k
    split = a.reshape(n_steps, k, n_envs, *a.shape[2:])
    return np.moveaxis(split, 0, 2).reshape(k, n_envs * n_steps, *a.shape[2:])


@dataclass
class SeedRollouts:
    """One rollout of each of K seeds, what a ``SeedGroup``'s hooks take: ``seeds[i]`` (also
    ``self[i]``) is seed i's ``Rollout``, and ``observations`` (K, N, obs_dim), ``actions``
    (K, N, act_dim) and ``critic_advantages`` (K, N) are every seed's samples in its buffer's
    flat order, as tensors: the vectorised engine makes them from its stacked arrays at once,
    ``of`` stacks given rollouts (K = 1 for a seed alone)."""

    seeds: list[Rollout]
    observations: th.Tensor
    actions: th.Tensor
    critic_advantages: th.Tensor

    @classmethod
    def of(cls, rollouts: Sequence[Rollout], device: th.device | str = "cpu") -> SeedRollouts:
        def stacked(name: str) -> th.Tensor:
            arrays = [Rollout.flatten(np.asarray(getattr(r, name), dtype=np.float32)) for r in rollouts]
            return th.as_tensor(np.stack(arrays), device=device)

        return cls(list(rollouts), stacked("observations"), stacked("actions"), stacked("critic_advantages"))

    def __len__(self) -> int:
        return len(self.seeds)

    def __getitem__(self, index: int) -> Rollout:
        return self.seeds[index]

    def __iter__(self) -> Iterator[Rollout]:
        return iter(self.seeds)


@dataclass(frozen=True)
class SeedPolicies:
    """What the engine hands a ``SeedGroup`` (``Baseline.seed_group``): the K seeds' current
    Gaussian policies as one function, ``distribution(obs (K, N, obs_dim)) → (μ (K, N, act_dim),
    σ (K, act_dim))`` without a graph, the device, and the cell's seed faults
    (``engine.faults.SeedFaults``; None: every seed alive, a raise propagates)."""

    distribution: Callable[[th.Tensor], tuple[th.Tensor, th.Tensor]]
    device: th.device
    faults: Any = None


class SeedGroup:
    """One baseline class over the K seeds of a cell (``Baseline.seed_group``), the one way a
    baseline reaches the vectorised engine: the per-iteration hooks of every seed in one call
    each. Each hook takes the K seeds' ``SeedRollouts`` (or ``StackedMinibatch``) and returns one
    item per seed, in the order of the seeds; ``policy_loss`` returns the (K,) actor losses.
    ``sync`` writes a stacked state back into each seed's own baseline instance, which is what
    gets saved (called before a seed is saved). The default group (``base.PerSeedGroup``) calls
    each seed's own hooks; a class whose seeds share work (their networks stacked, one V_oc)
    returns its own."""

    def fit_before_update(self, rollouts: SeedRollouts) -> list[dict[str, float]]:
        raise NotImplementedError

    def advantages(self, rollouts: SeedRollouts) -> list[np.ndarray]:
        raise NotImplementedError

    def policy_loss(self, mb: StackedMinibatch) -> th.Tensor:
        return mb.clipped_surrogate

    def fit_after_update(self, rollouts: SeedRollouts) -> list[dict[str, float]]:
        return [{} for _ in rollouts]

    def has_own_loss(self) -> bool:
        """Whether ``policy_loss`` is more than the clipped surrogate (else the engine skips it)."""
        return type(self).policy_loss is not SeedGroup.policy_loss

    def reads_seed_policies(self) -> bool:
        """Whether a hook reads a seed's SB3 policy (``ctx.policy``, ``Minibatch.policy``): the
        engine then writes each seed's weights into it before every per-iteration hook."""
        return False

    def sync(self) -> None:
        """Every seed's stacked state into its own instance."""
