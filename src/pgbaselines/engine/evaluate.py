"""Evaluation of K stacked policies in one batched env: the sb3 engine's
``evaluate_policy_outcomes`` for every seed at once.

Seed k runs ``episodes`` episodes, one per env copy, copy j seeded ``eval_seeds[k] + j`` (the
sb3 engine's evaluation seeds), with the mean action (``deterministic``) or a sample drawn from
the seed's own evaluation generator; each copy's first episode counts.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pgbaselines.engine.stacked import StackedActorCritic
from pgbaselines.harness.evaluation import EvaluationEnv, evaluation_row


def evaluate_stacked(net: StackedActorCritic, env: EvaluationEnv, action_space: Any, eval_seeds: Sequence[int],
                     episodes: int, deterministic: bool,
                     rngs: Sequence[np.random.Generator]) -> list[dict[str, float]]:
    """Every seed's evaluation row. ``env`` is the cell's evaluation env, reused across its
    evaluations; ``action_space`` the env's (a Box: actions are clipped to it)."""
    k = len(eval_seeds)
    seeds = [s + j for s in eval_seeds for j in range(episodes)]
    low, high = action_space.low, action_space.high
    std = np.exp(net.named_views()["log_std"].detach().cpu().numpy()[:, None, :])

    def act(obs: np.ndarray) -> np.ndarray:
        actions = net.mean_np(np.asarray(obs, dtype=np.float32).reshape(k, episodes, -1))
        if not deterministic:
            noise = np.stack([rng.standard_normal(actions.shape[1:], dtype=np.float32) for rng in rngs])
            actions = actions + std * noise
        return np.clip(actions.reshape(len(seeds), -1), low, high)

    returns, lengths, final_infos = env.episodes(seeds, act)
    part = [slice(i * episodes, (i + 1) * episodes) for i in range(k)]
    return [evaluation_row(returns[p], lengths[p], final_infos[p]) for p in part]
