"""Evaluation episodes, the same for both engines: each env copy's first episode counts, and its
final ``info`` gives the outcome rates (``pgbaselines.envs.outcomes``). ``EvaluationEnv`` keeps
one env for every evaluation of a trial or cell and reseeds its copies."""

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


class EvaluationEnv:
    """The env copies of a trial's (or cell's) evaluations, built at the first and reseeded for each
    later one (copy j reset with ``seeds[j]``) instead of built anew: building a MuJoCo copy parses
    its XML model, which costs most of a PointMaze evaluation, and a 5-seed PointMaze cell
    evaluates 31 times (``pgbaselines perf evaluation`` measures both routes). A reseeded copy
    plays the episode a fresh one would (``tests/harness/test_evaluation.py``), so the numbers
    are those of fresh copies."""

    def __init__(self, env_id: str, env_config: Any) -> None:
        self.env_id, self.env_config = env_id, env_config
        self._env: Any = None

    def episodes(self, seeds: Sequence[int], act: Callable[[np.ndarray], np.ndarray],
                 ) -> tuple[np.ndarray, np.ndarray, list[dict]]:
        """``first_episodes`` of one copy per seed (copy j seeded ``seeds[j]``)."""
        from pgbaselines.envs import make_vec, reseed_copies

        if self._env is not None and self._env.num_envs == len(seeds):
            reseed_copies(self._env, seeds)
        else:
            self.close()
            self._env = make_vec(self.env_id, len(seeds), config=self.env_config, seeds=seeds)
        return first_episodes(self._env, act, close=False)

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


def evaluation_row(returns: np.ndarray, lengths: np.ndarray, final_infos: Sequence[dict]) -> dict[str, float]:
    """``eval/<rate>`` of each outcome, the mean return and length."""
    rates = outcome_rates(list(final_infos))
    row = {f"eval/{o.rate_column}": rates[o.name] for o in EPISODE_OUTCOMES}
    row["eval/return"] = float(returns.mean())
    row["eval/length"] = float(lengths.mean())
    return row
