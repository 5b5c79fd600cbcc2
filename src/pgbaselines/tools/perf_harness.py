"""``pgbaselines perf harness``: the harness's cost against stock SB3, side by side in one process.

Rows (env-steps/s, higher is better; each timing is the best of ``repeats`` alternating runs
so that both sides see the same machine load):

1. ``BaselinePPO`` + ``vpi`` against stock ``PPO`` on the same batched env and settings —
   the paper settings (1 env × 1024 steps, minibatch 64, 10 epochs) and a larger-minibatch
   setting (16 envs × 256 steps, minibatch 512, 5 epochs); target ratio ≥ 0.95. The
   policy-gradient variance measurement (one extra backward per minibatch of epoch 0) is
   reported on and off.
2. The same through SB3's ``DummyVecEnv`` of single envs, for reference.
3. Per-iteration wall time of each registered baseline against ``vpi`` at the paper settings.
4. The speed-up of ``--workers 2`` over ``--workers 1`` on a small grid (target ≥ 1.8×).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from pgbaselines.baselines import available_baselines
from pgbaselines.envs import make_vec
from pgbaselines.harness.ppo import BaselinePPO

ENV_ID = "pgbaselines/CarNav-v1"
SETTINGS = {
    "paper (1×1024, mb 64, 10 ep)": {"n_envs": 1, "n_steps": 1024, "batch_size": 64, "n_epochs": 10},
    "large-batch (16×256, mb 512, 5 ep)": {"n_envs": 16, "n_steps": 256, "batch_size": 512, "n_epochs": 5},
}


def _steps_per_second(factory: Callable[[], Any], iterations: int) -> float:
    model = factory()
    steps = iterations * model.n_steps * model.n_envs
    model.learn(model.n_steps * model.n_envs)  # warm-up iteration (allocations, first compile paths)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def _best_alternating(factories: dict[str, Callable[[], Any]], iterations: int, repeats: int) -> dict[str, float]:
    best = dict.fromkeys(factories, 0.0)
    for _ in range(repeats):
        for name, factory in factories.items():
            best[name] = max(best[name], _steps_per_second(factory, iterations))
    return best


def _harness_factories(s: dict[str, int]) -> dict[str, Callable[[], Any]]:
    ppo_kwargs = {k: v for k, v in s.items() if k != "n_envs"} | {"seed": 0, "device": "cpu", "verbose": 0}

    def batched() -> Any:
        return make_vec(ENV_ID, s["n_envs"], seed=0)

    return {
        "stock": lambda: PPO("MlpPolicy", batched(), **ppo_kwargs),
        "ours": lambda: BaselinePPO("MlpPolicy", batched(), baseline="vpi", **ppo_kwargs),
        "ours_no_pgvar": lambda: BaselinePPO(
            "MlpPolicy", batched(), baseline="vpi", measure_pg_variance=False, **ppo_kwargs
        ),
        "stock_dummy": lambda: PPO("MlpPolicy", make_vec_env(ENV_ID, n_envs=s["n_envs"], seed=0), **ppo_kwargs),
    }


def harness_rows(iterations: int = 4, repeats: int = 3) -> list[dict[str, Any]]:
    th.set_num_threads(1)
    rows = []
    for label, s in SETTINGS.items():
        speeds = _best_alternating(_harness_factories(s), iterations, repeats)
        rows.append(
            {
                "setting": label,
                "stock PPO steps/s": speeds["stock"],
                "BaselinePPO vpi steps/s": speeds["ours"],
                "ratio": speeds["ours"] / speeds["stock"],
                "vpi without pg-variance": speeds["ours_no_pgvar"],
                "ratio (no pg-var)": speeds["ours_no_pgvar"] / speeds["stock"],
                "stock via DummyVecEnv": speeds["stock_dummy"],
            }
        )
    return rows


def baseline_rows(iterations: int = 2, repeats: int = 1) -> list[dict[str, Any]]:
    """Seconds per PPO iteration of every baseline at the paper settings, against vpi."""
    th.set_num_threads(1)
    s = SETTINGS["paper (1×1024, mb 64, 10 ep)"]
    ppo_kwargs = {k: v for k, v in s.items() if k != "n_envs"} | {"seed": 0, "device": "cpu", "verbose": 0}
    factories = {
        name: (lambda name=name: BaselinePPO("MlpPolicy", make_vec(ENV_ID, 1, seed=0), baseline=name, **ppo_kwargs))
        for name in available_baselines()
    }
    speeds = _best_alternating(factories, iterations, repeats)
    per_iteration = {name: s["n_steps"] / v for name, v in speeds.items()}
    return [
        {"baseline": name, "seconds/iteration": sec, "× vpi": sec / per_iteration["vpi"]}
        for name, sec in per_iteration.items()
    ]


def _small_grid() -> dict[str, Any]:
    return {
        "name": "perf-workers",
        "envs": [ENV_ID],
        "baselines": ["vpi"],
        "seeds": [0, 1, 2, 3],
        "iterations": 20,
        "ppo": {"n_steps": 1024, "batch_size": 64, "n_epochs": 10},
        "eval": {"every_iterations": 0, "episodes": 4},
        "save_model": False,
    }


def _grid_wall_seconds(**run_kwargs: Any) -> float:
    from rich.console import Console

    from pgbaselines.run.config import experiment_from_document
    from pgbaselines.run.runner import run_experiment

    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        run_experiment(experiment_from_document(_small_grid()), Path(tmp), console=Console(stderr=True, quiet=True),
                       command=["perf"], **run_kwargs)
        return time.perf_counter() - started


GRID_LABEL = "4 vpi trials × 20 iterations × 1024 steps (paper settings) on " + ENV_ID


def worker_rows() -> list[dict[str, Any]]:
    """Wall time of a 4-trial vpi grid with 1 and with 2 workers (fresh folders)."""
    one, two = _grid_wall_seconds(workers=1), _grid_wall_seconds(workers=2)
    return [{"grid": GRID_LABEL, "workers 1 [s]": one, "workers 2 [s]": two, "speed-up": one / two}]


def ray_rows() -> list[dict[str, Any]]:
    """The same grid on the local pool (2 workers) and on a local Ray instance (2 CPUs), with Ray's
    start-up measured apart: the backend's overhead on one machine."""
    from pgbaselines.run.ray_backend import ensure_ray

    local = _grid_wall_seconds(workers=2)
    started = time.perf_counter()
    ray = ensure_ray(None, num_cpus=2)
    startup = time.perf_counter() - started
    try:
        on_ray = _grid_wall_seconds(backend="ray")
    finally:
        ray.shutdown()
    return [{"grid": GRID_LABEL, "local pool ×2 [s]": local, "ray ×2 [s]": on_ray, "ray start-up [s]": startup,
             "ray / local": on_ray / local}]


def harness_perf_tables(iterations: int = 4) -> list[tuple[str, list[dict[str, Any]]]]:
    return [
        ("BaselinePPO(vpi) vs stock SB3 PPO, env-steps/s on " + ENV_ID, harness_rows(iterations)),
        ("seconds per PPO iteration at the paper settings", baseline_rows()),
        ("process-pool speed-up", worker_rows()),
    ]
