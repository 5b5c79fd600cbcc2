"""The ``Baseline`` plug-in interface of the PPO harness.

The harness (``pgbaselines.BaselinePPO``) keeps stable-baselines3's rollout collection, critic
V^π and clipped surrogate. Once per PPO iteration it hands the filled rollout to the baseline,
which returns the advantage the policy is updated with (paper eq. for ∇J:
A_t = G^λ_t − b(s_t)), and for every minibatch asks the baseline for the actor loss (the
default is SB3's clipped surrogate; action-dependent control variates add their correction).

Lifecycle, in the order the harness calls it::

    setup(ctx)                      once, when the model is built (ctx: spaces, policy, TaskSpec, γ, λ)
    callbacks()                     SB3 callbacks to run during rollouts (e.g. fill a replay buffer)
    per PPO iteration:
        fit_before_update(rollout)  fit own networks on the fresh batch (Stein φ, Q-Prop Q_w)
        advantages(rollout)         raw advantages (n_steps, n_envs), before PPO's normalisation
        policy_loss(mb)             per minibatch, every epoch: the actor loss to minimise
        fit_after_update(rollout)   fitting that must not see this batch's update (Stein `unbiased`)
    state_dict() / load_state_dict(state)   own networks, optimisers, replay buffer

When a saved model is loaded, ``load_state_dict`` runs *before* ``setup`` (so that a baseline
restored from the file need not rebuild what it saved, e.g. the OC value function); a baseline
must therefore accept its state without a context and apply it in ``setup``.

Every ``fit_*`` returns a dict of diagnostics (floats) that land in the per-iteration metrics
under ``baseline/<key>``. A baseline never touches the critic or the policy optimiser.
"""

from __future__ import annotations

import dataclasses
from abc import ABC
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces

from pgbaselines.envs.task_spec import TaskSpec

if TYPE_CHECKING:
    from stable_baselines3.common.buffers import RolloutBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.distributions import Distribution
    from stable_baselines3.common.policies import ActorCriticPolicy


@dataclass(frozen=True)
class NoConfig:
    """Config of a baseline that has no knobs."""


@dataclass
class BaselineContext:
    """What a baseline gets once, at set-up."""

    observation_space: spaces.Space
    action_space: spaces.Space
    policy: ActorCriticPolicy
    task_spec: TaskSpec | None  # None for an env that has no RL info (any gymnasium id)
    gamma: float
    gae_lambda: float
    n_envs: int
    n_steps: int
    seed: int | None
    device: th.device
    model: Any = None  # the BaselinePPO itself, for what the fields above do not cover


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
    """One filled rollout, arrays shaped (n_steps, n_envs, ...) as SB3 stores them.

    ``actions`` are the unclipped actions sampled from the policy (what SB3 stores);
    ``returns`` are the TD(λ) returns G^λ = GAE(V^π) + V^π the critic is trained on, and
    ``critic_advantages`` the GAE advantages of the critic (the ``vpi`` advantage).
    ``last_observations`` / ``last_values`` / ``last_dones`` describe the state after the last
    step (for bootstrapping). ``rewards`` are SB3's: at a time-limit truncation SB3 has already
    added γ V^π(terminal observation) to the reward (``OnPolicyAlgorithm.collect_rollouts`` does
    so whenever ``info["TimeLimit.truncated"]`` is set). ``truncations[(step, env)]``
    holds, for every episode cut by the time limit, its true final observation and the env's own
    reward of that step, so a baseline can bootstrap there with its own value or not at all
    (``rewards_at_truncation``).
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
    −mean(min(r·A, clip(r)·A)), computed with exactly SB3's operations.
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
    policy: ActorCriticPolicy
    epoch: int


class Baseline(ABC):  # noqa: B024 - every hook has a sensible default; subclasses override some
    """Base class of every baseline. Subclasses set ``name`` (via ``@register_baseline``),
    ``summary`` (one line for ``pgbaselines list``) and ``Config`` (a frozen dataclass)."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    Config: ClassVar[type] = NoConfig
    requires_task_spec: ClassVar[bool] = False
    # True for baselines that need a continuous (Box) action space; the runner checks it before
    # any trial starts
    requires_continuous_actions: ClassVar[bool] = False
    # True for baselines whose advantage depends on the action (Stein, Q-Prop): the
    # estimator-correctness harness then checks them with their own correction term.
    action_dependent: ClassVar[bool] = False

    def __init__(self, config: Any = None) -> None:
        self.config = config if config is not None else self.Config()
        if not isinstance(self.config, self.Config):
            raise TypeError(f"{type(self).__name__} expects a {self.Config.__name__}, got {type(config).__name__}")
        self.ctx: BaselineContext | None = None

    # ---- lifecycle ---------------------------------------------------------------------------
    @classmethod
    def prepare(cls, config: Any, task_spec: TaskSpec | None, workers: int) -> dict[str, Any]:
        """Work shared by every trial of one (env, config) pair, done once by the runner in its
        own process before the trials start, with ``workers`` processes to use (e.g. the OC
        baseline builds its value function into the cache so that trials only load it). It must
        not change any trial's numbers: a trial gives the same result whether or not it ran.
        Returns facts to print (may be empty)."""
        return {}

    def setup(self, ctx: BaselineContext) -> None:
        if self.requires_task_spec and ctx.task_spec is None:
            from pgbaselines.envs.config_tools import ConfigError

            raise ConfigError(
                f"baseline {self.name!r} needs the env's TaskSpec (RL info) and this env has none; "
                "use an env of pgbaselines (see `pgbaselines list`) or a baseline without that need"
            )
        self.ctx = ctx

    def callbacks(self) -> list[BaseCallback]:
        return []

    def fit_before_update(self, rollout: Rollout) -> dict[str, float]:
        return {}

    def advantages(self, rollout: Rollout) -> np.ndarray:
        """Raw advantages (n_steps, n_envs) for the policy update; default: the critic's GAE."""
        return rollout.critic_advantages

    def policy_loss(self, mb: Minibatch) -> th.Tensor:
        """Actor loss of one minibatch; default: SB3's clipped surrogate."""
        return mb.clipped_surrogate

    def fit_after_update(self, rollout: Rollout) -> dict[str, float]:
        return {}

    # ---- persistence -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume this baseline mid-training (tensors, arrays, numbers)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state:
            raise ValueError(f"baseline {self.name!r} has no state to load, got keys {sorted(state)}")

    def trial_info(self) -> dict[str, Any]:
        """Facts a trial records in its ``result.json`` (e.g. the OC cache key it used)."""
        return {}

    def config_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self.config)
