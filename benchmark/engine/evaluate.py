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
from pgbaselines.envs import make_vec
from pgbaselines.envs.outcomes import EPISODE_OUTCOMES, outcome_rates


def evaluate_stacked(net: StackedActorCritic, env_id: str, env_config: Any, eval_seeds: Sequence[int], episodes: int,
                     deterministic: bool, rngs: Sequence[np.random.Generator]) -> list[dict[str, float]]:
    k = len(eval_seeds)
    seeds = [s + j for s in eval_seeds for j in range(episodes)]
    env = make_vec(env_id, len(seeds), config=env_config, seeds=seeds)
    low, high = env.action_space.low, env.action_space.high
    obs = np.asarray(env.reset(), dtype=np.float32)
    finished = np.zeros(len(seeds), dtype=bool)
    returns = np.zeros(len(seeds))
    lengths = np.zeros(len(seeds))
    final_infos: list[dict[str, Any]] = [{} for _ in seeds]
    log_std = net.params["log_std"].detach().cpu().numpy()[:, None, :]
    while not finished.all():
        actions = net.mean_np(obs.reshape(k, episodes, -1))
        if not deterministic:
            noise = np.stack([rng.standard_normal(actions.shape[1:], dtype=np.float32) for rng in rngs])
            actions = actions + np.exp(log_std) * noise
        obs, rewards, dones, infos = env.step(np.clip(actions.reshape(len(seeds), -1), low, high))
        obs = np.asarray(obs, dtype=np.float32)
        active = ~finished
        returns[active] += rewards[active]
        lengths[active] += 1
        for i in np.flatnonzero(active & dones):
            final_infos[i] = infos[i]
            finished[i] = True
    env.close()
    out = []
    for seed_index in range(k):
        part = slice(seed_index * episodes, (seed_index + 1) * episodes)
        rates = outcome_rates(final_infos[part])
        row = {f"eval/{o.rate_column}": rates[o.name] for o in EPISODE_OUTCOMES}
        row["eval/return"] = float(returns[part].mean())
        row["eval/length"] = float(lengths[part].mean())
        out.append(row)
    return out
