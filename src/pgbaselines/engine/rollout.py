"""One rollout of K seeds in one batched env: SB3's ``collect_rollouts``, every seed at once.

Env copy ``c = k · n_envs + i`` is copy i of seed k. Per step: one numpy forward for all seeds,
actions a = μ + σ ε with ε drawn from each seed's own generator (the whole rollout's ε drawn at
its start), clipped to the action bounds for the env and stored unclipped (as SB3 does); at a
time-limit truncation the reward gets SB3's bootstrap γ V^π(final observation). Per seed the
rollout records what the harness's callbacks record: the final ``info`` of each ended episode
(outcome rates; its label at (step, env), ``Rollout.episode_ends``) and each truncation's final
observation and raw reward (``Rollout.truncations``).
Per seed it also keeps the final observation of every ended episode (``Rollout.final_observations``:
Q-Prop feeds its replay from the rollout). No SB3 callback runs here: a baseline with rollout
callbacks runs on the sb3 engine only (``engine.cell``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from pgbaselines.baselines.base import TimeLimitEnd
from pgbaselines.engine.faults import SeedFaults
from pgbaselines.engine.stacked import StackedActorCritic
from pgbaselines.harness.metrics import episode_label

if TYPE_CHECKING:
    from pgbaselines.run.trial_config import PPOConfig


@dataclass(frozen=True)
class RolloutSettings:
    """The PPO keys a rollout and its GAE read: fields of ``PPOConfig`` by the same names (``of``),
    the one path of γ and λ into the collector's time-limit bootstrap, the GAE and every ``Rollout``."""

    n_steps: int  # env steps per env copy per iteration
    n_envs: int  # env copies per seed
    gamma: float  # discount per env step
    gae_lambda: float  # GAE λ of the critic's advantage

    @classmethod
    def of(cls, ppo: PPOConfig) -> RolloutSettings:
        """The settings of a PPO config, every field taken by its name (one that ``PPOConfig``
        lacks is an AttributeError here, not a silent default)."""
        return cls(**{f.name: getattr(ppo, f.name) for f in dataclasses.fields(cls)})


@dataclass
class StackedRollout:
    """Arrays (n_steps, K · n_envs, …) as SB3's buffer stores them, and per-seed records."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    episode_starts: np.ndarray
    values: np.ndarray
    log_probs: np.ndarray
    last_observations: np.ndarray = field(default_factory=lambda: np.zeros(0))
    last_values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    last_dones: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ended: list[list[dict[str, Any]]] = field(default_factory=list)  # per seed: final infos
    truncations: list[dict[tuple[int, int], TimeLimitEnd]] = field(default_factory=list)  # per seed
    episode_ends: list[dict[tuple[int, int], str]] = field(default_factory=list)  # per seed: outcome labels
    final_observations: list[dict[tuple[int, int], np.ndarray]] = field(default_factory=list)  # per seed


class RolloutCollector:
    """Steps one VecEnv of K · n_envs copies with K stacked policies."""

    def __init__(self, env: Any, net: StackedActorCritic, settings: RolloutSettings,
                 noise_rngs: Sequence[np.random.Generator], faults: SeedFaults | None = None) -> None:
        self.env, self.net = env, net
        self.n_envs, self.n_steps, self.gamma = settings.n_envs, settings.n_steps, settings.gamma
        self.k = net.k
        self.noise_rngs = list(noise_rngs)
        self.faults = faults or SeedFaults(self.k)
        space = env.action_space
        self.act_dim = int(np.prod(space.shape))
        self.low, self.high = space.low, space.high
        self.obs_dim = int(np.prod(env.observation_space.shape))
        self.last_obs = np.asarray(env.reset(), dtype=np.float32)
        self.last_starts = np.ones(self.k * self.n_envs, dtype=bool)
        self.num_timesteps = 0  # per seed
        self._env_seconds = 0.0  # [s] inside env.step since the last ``pop_env_seconds``

    def _stack(self, flat: np.ndarray) -> np.ndarray:
        return flat.reshape(self.k, self.n_envs, *flat.shape[1:])

    def collect(self) -> StackedRollout:
        k, n, steps, copies = self.k, self.n_envs, self.n_steps, self.k * self.n_envs
        out = StackedRollout(
            observations=np.zeros((steps, copies, self.obs_dim), dtype=np.float32),
            actions=np.zeros((steps, copies, self.act_dim), dtype=np.float32),
            rewards=np.zeros((steps, copies), dtype=np.float32),
            episode_starts=np.zeros((steps, copies), dtype=np.float32),
            values=np.zeros((steps, copies), dtype=np.float32),
            log_probs=np.zeros((steps, copies), dtype=np.float32),
            ended=[[] for _ in range(k)], truncations=[{} for _ in range(k)], episode_ends=[{} for _ in range(k)],
            final_observations=[{} for _ in range(k)],
        )
        noise = np.stack([rng.standard_normal((steps, n, self.act_dim), dtype=np.float32) for rng in self.noise_rngs])
        dones = self.last_starts
        for step in range(steps):
            actions, values, log_probs = self.net.act(self._stack(self.last_obs), noise[:, step])
            actions = actions.reshape(copies, self.act_dim)
            clock = time.perf_counter()
            new_obs, rewards, dones, infos = self.env.step(np.clip(actions, self.low, self.high))
            self._env_seconds += time.perf_counter() - clock
            new_obs = np.asarray(new_obs, dtype=np.float32)
            rewards = np.asarray(rewards, dtype=np.float32).copy()
            self.num_timesteps += n
            ended = np.flatnonzero(dones)
            truncated = [c for c in ended.tolist() if infos[c].get("TimeLimit.truncated", False)
                         and infos[c].get("terminal_observation") is not None]
            for c in ended.tolist():
                out.ended[c // n].append(dict(infos[c]))
                out.episode_ends[c // n][(step, c % n)] = episode_label(infos[c])
                if infos[c].get("terminal_observation") is not None:
                    out.final_observations[c // n][(step, c % n)] = np.array(infos[c]["terminal_observation"],
                                                                             dtype=np.float32, copy=True)
            for c in truncated:
                final = np.array(infos[c]["terminal_observation"], dtype=np.float32, copy=True)
                out.truncations[c // n][(step, c % n)] = TimeLimitEnd(final, float(rewards[c]))
            if truncated:
                finals = np.zeros((copies, self.obs_dim), dtype=np.float32)
                finals[truncated] = [out.truncations[c // n][(step, c % n)].observation for c in truncated]
                final_values = self.net.values_np(self._stack(finals)).reshape(copies)
                for c in truncated:
                    rewards[c] += np.float32(self.gamma) * final_values[c]  # SB3's time-limit bootstrap
            out.observations[step] = self.last_obs
            out.actions[step] = actions
            out.rewards[step] = rewards
            out.episode_starts[step] = self.last_starts
            out.values[step] = values.reshape(copies)
            out.log_probs[step] = log_probs.reshape(copies)
            self.last_obs, self.last_starts = new_obs, np.asarray(dones, dtype=bool)
        out.last_observations = self.last_obs.copy()
        out.last_values = self.net.values_np(self._stack(self.last_obs)).reshape(copies).astype(np.float32)
        out.last_dones = np.asarray(dones, dtype=bool).copy()
        return out

    def pop_env_seconds(self) -> float:
        seconds, self._env_seconds = self._env_seconds, 0.0
        return seconds
