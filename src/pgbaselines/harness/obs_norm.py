"""Observation normalisation inside the policy: running mean/std, clipped (the OC authors' PPO).

The authors' PPO (OpenAI baselines ``ppo1``) normalises observations inside the policy network
with a running mean and standard deviation and clips them to ±5; the statistics are updated
once per iteration from the rollout's observations, after the optimisation epochs (so the
epochs' probability ratios start at 1 against the log-probabilities the rollout stored; the next
rollout uses the new statistics; ``BaselinePPO.train``). Doing it in
the policy (a features extractor) rather than with SB3's ``VecNormalize`` keeps the rollout
buffer raw, so a baseline that reads the state (V_oc, Stein's φ, Q-Prop's Q_w) sees raw
observations, and the statistics are saved with the policy's ``state_dict``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

__all__ = ["NormalizedObservations", "update_observation_statistics"]


class NormalizedObservations(BaseFeaturesExtractor):
    """Flatten, then ``clip((obs − mean) / sqrt(var + ε), ±clip)`` with running statistics."""

    def __init__(self, observation_space: spaces.Box, clip: float = 5.0, epsilon: float = 1e-8) -> None:
        size = int(np.prod(observation_space.shape))
        super().__init__(observation_space, features_dim=size)
        if not clip > 0.0:
            raise ValueError(f"clip must be > 0, got {clip}")
        self.clip, self.epsilon = float(clip), float(epsilon)
        # buffers, not parameters: saved and loaded with the policy, never trained
        self.register_buffer("mean", th.zeros(size, dtype=th.float64))
        self.register_buffer("var", th.ones(size, dtype=th.float64))
        self.register_buffer("count", th.tensor(1e-4, dtype=th.float64))  # SB3 RunningMeanStd's prior

    def update(self, observations: np.ndarray) -> None:
        """Fold a batch (..., obs_dim) into the statistics (Chan's parallel update, as SB3's
        ``RunningMeanStd``)."""
        rms = RunningMeanStd(shape=self.mean.shape)
        rms.mean, rms.var, rms.count = self.mean.numpy().copy(), self.var.numpy().copy(), float(self.count)
        rms.update(np.asarray(observations, dtype=np.float64).reshape(-1, self.mean.shape[0]))
        self.mean.copy_(th.as_tensor(rms.mean))
        self.var.copy_(th.as_tensor(rms.var))
        self.count.fill_(rms.count)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        flat = th.flatten(observations, start_dim=1)
        scaled = (flat - self.mean.to(flat.dtype)) / th.sqrt(self.var.to(flat.dtype) + self.epsilon)
        return th.clamp(scaled, -self.clip, self.clip)


def update_observation_statistics(policy: Any, observations: np.ndarray) -> None:
    """Update every ``NormalizedObservations`` of a policy (shared or separate actor/critic
    extractors) with the rollout's observations; a policy without one is left alone."""
    seen: set[int] = set()
    for module in policy.modules():
        if isinstance(module, NormalizedObservations) and id(module) not in seen:
            seen.add(id(module))
            module.update(observations)
