"""Stepping speed of HighwayNav-v1 (highway-env's car): its rows of ``pgbaselines perf envs``.

``highway_perf_rows()`` measures env-steps/s with uniform random actions in [−1, 1]² and
auto-resets, as in training, with the row keys of ``perf_envs.env_perf_table``:

- ``single``: one ``make_env`` env (gymnasium wrappers included), CPU time of this process;
- ``subproc`` ×2: SB3 ``SubprocVecEnv`` of 2 Monitor-wrapped envs, wall-clock time (the work is in
  the child processes, so another job on the machine's cores counts against this row);
- ``dummy`` ×64: SB3 ``DummyVecEnv`` of 64 Monitor-wrapped envs (what ``make_vec`` returns), CPU
  time, the reference of the ``speedup_vs_dummy64`` column as in the numpy envs' rows;
- ``parking-v0`` ``single``: highway-env's own parking env (built-in observation and reward,
  pandas inside), for reference.

Figures: the README's speed table (``pgbaselines perf envs``); ``profile_highway()`` shows where a
single env's time goes (cProfile of 10,000 steps). Most of it is highway-env's ``Road.step``
(collision handling, the vehicle's closest-lane lookup), then our ray-cast observation. Two
choices of the env keep the collision part down: its broad phase
(``HighwayNavConfig.broad_phase``) hands the road only the objects within reach of the car this
step (identical results, a test checks it), and the walls are cut into 10 m pieces so that
highway-env's bounding-circle pre-check rejects all but the nearest pieces (four whole walls
pass it everywhere and cost a polygon test every sub-step).
"""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import gymnasium as gym

from pgbaselines.tools.perf_timing import measure_steps, single_env_stepper, vec_env_stepper

HIGHWAY_ID = "pgbaselines/HighwayNav-v1"
_CHUNK_SECONDS = 0.05  # [s] per measured chunk


def _monitored(env_id: str) -> gym.Env:
    """A Monitor-wrapped env (module level, so SubprocVecEnv can pickle the factory)."""
    from stable_baselines3.common.monitor import Monitor

    from pgbaselines.envs import make_env

    return Monitor(make_env(env_id))


def highway_perf_rows(seconds_per_row: float = 1.0) -> list[dict[str, Any]]:
    """Rows with the keys of ``perf_envs.env_perf_table``: ``env``, ``mode``, ``n_envs``,
    ``steps_per_s`` (best chunk), ``steps_per_s_mean`` and ``speedup_vs_dummy64`` (against this
    env's ``DummyVecEnv`` ×64 row). Modes: ``single``, ``subproc`` ×2 (wall clock), ``dummy`` ×64
    and highway-env's ``parking-v0`` ``single``; see the module docstring."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from pgbaselines.envs import make_env, make_vec

    cpu, wall = time.process_time, time.perf_counter
    plan: list[tuple[str, str, int, Callable[[], float], Callable[[], Any]]] = [
        (HIGHWAY_ID, "single", 1, cpu, lambda: make_env(HIGHWAY_ID)),
        (HIGHWAY_ID, "subproc", 2, wall, lambda: _seeded(SubprocVecEnv([partial(_monitored, HIGHWAY_ID)] * 2))),
        (HIGHWAY_ID, "dummy", 64, cpu, lambda: make_vec(HIGHWAY_ID, 64, seed=0)),
        ("parking-v0", "single", 1, cpu, _parking),
    ]
    rows = []
    for env_id, mode, n, clock, build in plan:
        env = build()
        try:
            step = single_env_stepper(env) if isinstance(env, gym.Env) else vec_env_stepper(env)
            best, mean = measure_steps(step, n, seconds_per_row, clock, chunk_seconds=_CHUNK_SECONDS)
        finally:
            env.close()
        rows.append({"env": env_id, "mode": mode, "n_envs": n, "steps_per_s": round(best),
                     "steps_per_s_mean": round(mean)})
    dummy = next(r["steps_per_s"] for r in rows if r["mode"] == "dummy")
    for r in rows:
        r["speedup_vs_dummy64"] = round(r["steps_per_s"] / dummy, 2)
    return rows


def _seeded(venv: Any) -> Any:
    """A VecEnv seeded like ``make_vec(..., seed=0)`` (SB3 applies it at the next reset)."""
    venv.seed(0)
    return venv


def _parking() -> gym.Env:
    """highway-env's own parking env with its default (pandas-based) observation, for reference."""
    import highway_env  # noqa: F401  (registers highway-env's ids)

    return gym.make("parking-v0")


def profile_highway(steps: int = 5000, top: int = 15) -> str:
    """cProfile of ``steps`` single-env steps (random actions, auto-reset); the ``top`` entries by
    internal time, as text."""
    from pgbaselines.envs import make_env

    step = single_env_stepper(make_env(HIGHWAY_ID))
    prof = cProfile.Profile()
    prof.enable()
    for k in range(steps):
        step(k)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    return out.getvalue()


if __name__ == "__main__":  # SubprocVecEnv's children re-import this module safely
    for row in highway_perf_rows():
        print(row)
    print(profile_highway())
