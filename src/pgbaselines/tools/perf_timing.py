"""Timing primitives of the speed benchmarks: seeded random-action steppers and a chunked
CPU-time (or wall-time) measurement that reports the best chunk (like ``timeit``) and the mean."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

_CHUNK_SECONDS = 0.02  # [s] CPU time per measured chunk


def measure_steps(step: Callable[[int], None], env_steps_per_call: int, seconds: float,
                  clock: Callable[[], float] = time.process_time,
                  chunk_seconds: float = _CHUNK_SECONDS) -> tuple[float, float]:
    """(best chunk, mean) env-steps/s of ``step(k)`` calls over ``seconds`` of ``clock`` (CPU time
    by default; wall time for multi-process envs)."""
    step(0)  # warm-up, and the first call's cost does not count
    t0 = clock()
    step(1)
    calls_per_chunk = max(1, int(chunk_seconds / max(clock() - t0, 1e-6)))
    best, total_calls, total_time, k = 0.0, 0, 0.0, 2
    while total_time < seconds:
        t0 = clock()
        for _ in range(calls_per_chunk):
            step(k)
            k += 1
        dt = max(clock() - t0, 1e-9)
        best = max(best, calls_per_chunk * env_steps_per_call / dt)
        total_calls += calls_per_chunk
        total_time += dt
    return best, total_calls * env_steps_per_call / total_time


def single_env_stepper(env: Any) -> Callable[[int], None]:
    """``step(k)``: one step of a gymnasium env with seeded random actions, resetting at episode end."""
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (1000, 2)).astype(np.float32)

    def step(k: int) -> None:
        _, _, terminated, truncated, _ = env.step(actions[k % 1000])
        if terminated or truncated:
            env.reset()

    return step


def vec_env_stepper(venv: Any) -> Callable[[int], None]:
    """``step(k)``: one step of every copy of an SB3 VecEnv with seeded random actions."""
    venv.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (100, venv.num_envs, 2)).astype(np.float32)

    def step(k: int) -> None:
        venv.step(actions[k % 100])

    return step
