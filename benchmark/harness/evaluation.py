"""Evaluation episodes, the same for both engines: each env copy's first episode counts, and its
final ``info`` gives the outcome rates (``pgbaselines.envs.outcomes``)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from pgbaselines.envs.outcomes import EPISODE_OUTCOMES, outcome_rates


def first_episodes(env: Any, act: Callable[[np.ndarray], np.ndarray],
                   close: bool = True) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Step every copy of ``env`` with ``act(observations)`` until each has ended one episode;
    (returns, lengths, final infos) of those first episodes. Closes the env unless ``close`` is
    False (a caller that reseeds it for more episodes)."""
    n = env.num_envs
    obs = env.reset()
    finished = np.zeros(n, dtype=bool)
    returns = np.zeros(n)
    lengths = np.zeros(n)
    final_infos: list[dict[str, Any]] = [{} for _ in range(n)]
    while not finished.all():
        obs, rewards, dones, infos = env.step(act(obs))
        active = ~finished
        returns[active] += rewards[active]
        lengths[active] += 1
        for i in np.flatnonzero(active & dones):
            final_infos[i] = infos[i]
            finished[i] = True
    if close:
        env.close()
    return returns, lengths, final_infos


def evaluation_row(returns: np.ndarray, lengths: np.ndarray, final_infos: Sequence[dict]) -> dict[str, float]:
    """``eval/<rate>`` of each outcome, the mean return and length."""
    rates = outcome_rates(list(final_infos))
    row = {f"eval/{o.rate_column}": rates[o.name] for o in EPISODE_OUTCOMES}
    row["eval/return"] = float(returns.mean())
    row["eval/length"] = float(lengths.mean())
    return row
