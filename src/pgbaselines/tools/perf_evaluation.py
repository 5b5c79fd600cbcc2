"""Evaluation cost: the copies of every evaluation built anew (the route without ``EvaluationEnv``)
against one ``EvaluationEnv`` reseeded for each, side by side in this process.

``evaluation_perf_rows`` is wired to ``pgbaselines perf evaluation``. Each row plays the same
evaluations (``episodes`` copies seeded 0 … episodes − 1, a fixed deterministic policy of the
observation) and reports CPU seconds per evaluation (``time.process_time``; the best of the
evaluations after the first, and the first, which builds the copies on both routes), and checks
that both routes gave the same returns.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np


def _policy(dims: int) -> Any:
    def act(obs: np.ndarray) -> np.ndarray:
        return np.tanh(np.asarray(obs)[:, :dims] * 3.0)

    return act


def evaluation_perf_rows(env_ids: list[str], episodes: int, evaluations: int) -> list[dict[str, Any]]:
    """Per env: one row per route with ``first_s``, ``later_s`` (best later evaluation), and the
    reused route's ``speedup`` of later evaluations against the rebuilt one."""
    from pgbaselines.envs import make_env
    from pgbaselines.harness.evaluation import EvaluationEnv

    rows: list[dict[str, Any]] = []
    for env_id in env_ids:
        probe = make_env(env_id)
        act = _policy(int(np.prod(probe.action_space.shape or (1,))))
        probe.close()
        seeds = range(episodes)
        reused = EvaluationEnv(env_id, None)
        times: dict[str, list[float]] = {"rebuilt": [], "reused": []}
        returns: dict[str, list[np.ndarray]] = {"rebuilt": [], "reused": []}
        for _ in range(evaluations):  # interleaved, so that a disturbance hits both routes alike
            for route in ("rebuilt", "reused"):
                env = EvaluationEnv(env_id, None) if route == "rebuilt" else reused
                t0 = time.process_time()
                returns[route].append(env.episodes(seeds, act)[0])
                times[route].append(time.process_time() - t0)
                if route == "rebuilt":
                    env.close()
        reused.close()
        same = all(np.array_equal(a, b) for a, b in zip(returns["rebuilt"], returns["reused"], strict=True))
        later = {r: min(t[1:]) if len(t) > 1 else float("nan") for r, t in times.items()}
        for route in ("rebuilt", "reused"):
            rows.append({"env": env_id, "route": route, "copies": episodes, "first_s": round(times[route][0], 3),
                         "later_s": round(later[route], 3),
                         "speedup": round(later["rebuilt"] / max(later[route], 1e-9), 2),
                         "same_returns": same})
    return rows
