"""Env stepping speed: single gymnasium env vs the batched numpy VecEnv vs SB3's DummyVecEnv.

``env_perf_table()`` is wired to ``pgbaselines perf envs``; importing this module does nothing.
Speeds are env-steps per second of CPU time of this process (``time.process_time``), so another
job on the machine does not count against us; each row is measured in short chunks and reports
the best chunk (like ``timeit``, the least disturbed run) and the mean over all chunks. Actions
are uniform random in [−1, 1]² from a seeded generator, with auto-resets as in training.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pgbaselines.tools.perf_timing import measure_steps, single_env_stepper, vec_env_stepper

BATCH_SIZES = (1, 16, 64)
DUMMY_SIZE = 64


def env_perf_table(seconds_per_row: float = 1.0, env_ids: tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """One row per (env, mode): ``env``, ``mode``, ``n_envs``, ``steps_per_s`` (best chunk),
    ``steps_per_s_mean`` and ``speedup_vs_dummy64`` (best vs best of the DummyVecEnv row, N = 64).

    Modes: ``single`` (``gymnasium.make`` env with its wrappers, reset on episode end),
    ``batched`` at N = 1, 16, 64 (``BatchedVecEnv``) and ``dummy`` at N = 64 (SB3 ``DummyVecEnv``
    of Monitor-wrapped single envs, the route SB3's ``make_vec_env`` takes). HighwayNav-v1 has no
    batched core: its rows come from ``pgbaselines.tools.perf_highway.highway_perf_rows``.
    """
    from pgbaselines.envs import ENV_IDS, make_env, make_vec

    rows: list[dict[str, Any]] = []
    for env_id in env_ids or ENV_IDS:
        if env_id == "pgbaselines/HighwayNav-v1":  # no batched core: single, SubprocVecEnv ×2, dummy ×64
            from pgbaselines.tools.perf_highway import highway_perf_rows

            rows += highway_perf_rows(seconds_per_row)
            continue
        plan: list[tuple[str, int, Callable[[int], None]]] = [("single", 1, single_env_stepper(make_env(env_id)))]
        plan += [("batched", n, vec_env_stepper(make_vec(env_id, n, seed=0))) for n in BATCH_SIZES]
        plan.append(("dummy", DUMMY_SIZE, vec_env_stepper(make_vec(env_id, DUMMY_SIZE, seed=0, vectorize="dummy"))))
        env_rows = []
        for mode, n, step in plan:
            best, mean = measure_steps(step, n, seconds_per_row)
            env_rows.append({"env": env_id, "mode": mode, "n_envs": n,
                             "steps_per_s": round(best), "steps_per_s_mean": round(mean)})
        dummy = next(r["steps_per_s"] for r in env_rows if r["mode"] == "dummy")
        for r in env_rows:
            r["speedup_vs_dummy64"] = round(r["steps_per_s"] / dummy, 2)
        rows += env_rows
    return rows


def format_perf_table(rows: list[dict[str, Any]]) -> str:
    """Plain-text table of ``env_perf_table`` rows."""
    head = f"{'env':26s} {'mode':8s} {'N':>3s} {'steps/s best':>13s} {'steps/s mean':>13s} {'vs dummy64':>10s}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['env']:26s} {r['mode']:8s} {r['n_envs']:3d} {r['steps_per_s']:13,d} "
                     f"{r['steps_per_s_mean']:13,d} {r['speedup_vs_dummy64']:9.1f}x")
    return "\n".join(lines)
