"""Wall-time cost of the action-dependent baselines against ``vpi`` at the paper's PPO settings.

``baseline_cost_table`` builds one ``BaselinePPO`` per baseline in this process (same env id,
seed, n_steps 1024, 1 env, minibatch 64, 10 epochs, one torch thread) and runs one warm-up
iteration each (fills Q-Prop's replay buffer, warms φ). It then times ``iterations`` rounds in
which every model runs one PPO iteration in turn (interleaved, so a change of machine load hits
all baselines alike) and reports per baseline the median wall time per iteration (rollout +
update), the median process CPU time (less sensitive to other processes on a shared machine),
the median update part alone (``train/update_seconds``) and both ratios to ``vpi``.
Targets (``COST_TARGETS``, reported per row): stein ≤ 1.5×, qprop ≤ 2× the time of ``vpi``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch as th

PAPER_PPO_SETTINGS: dict[str, Any] = {"n_steps": 1024, "batch_size": 64, "n_epochs": 10}
COST_TARGETS: dict[str, float] = {"stein": 1.5, "qprop": 2.0}


def _build(env_id: str, baseline: str, kwargs: Mapping[str, Any], seed: int) -> Any:
    from stable_baselines3.common.env_util import make_vec_env

    from pgbaselines.harness.ppo import BaselinePPO

    env = make_vec_env(env_id, n_envs=1, seed=seed)
    return BaselinePPO(
        "MlpPolicy", env, baseline=baseline, baseline_kwargs=dict(kwargs), seed=seed, **PAPER_PPO_SETTINGS
    )


def baseline_cost_table(
    env_id: str = "Pendulum-v1",
    iterations: int = 3,
    baselines: Sequence[str] = ("vpi", "stein", "qprop"),
    baseline_kwargs: Mapping[str, Mapping[str, Any]] | None = None,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Rows ``{baseline, seconds_per_iteration, cpu_seconds_per_iteration, update_seconds,
    ratio_vs_vpi, cpu_ratio_vs_vpi, target, within_target}`` (medians over ``iterations``
    interleaved rounds; ``vpi`` is always included, as the reference; the target is checked on
    the wall-time ratio)."""
    names = ["vpi", *[b for b in baselines if b != "vpi"]]
    n_steps = PAPER_PPO_SETTINGS["n_steps"]
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        models = {name: _build(env_id, name, (baseline_kwargs or {}).get(name, {}), seed) for name in names}
        wall: dict[str, list[float]] = {name: [] for name in names}
        cpu: dict[str, list[float]] = {name: [] for name in names}
        update: dict[str, list[float]] = {name: [] for name in names}
        for model in models.values():
            model.learn(n_steps)  # warm-up iteration
        for _ in range(iterations):
            for name, model in models.items():
                w0, c0 = time.perf_counter(), time.process_time()
                model.learn(n_steps, reset_num_timesteps=False)
                wall[name].append(time.perf_counter() - w0)
                cpu[name].append(time.process_time() - c0)
                update[name].append(model.last_iteration_metrics["train/update_seconds"])
        for model in models.values():
            model.env.close()
    finally:
        th.set_num_threads(threads)
    ref_wall, ref_cpu = float(np.median(wall["vpi"])), float(np.median(cpu["vpi"]))
    rows = []
    for name in names:
        seconds, cpu_seconds = float(np.median(wall[name])), float(np.median(cpu[name]))
        target = COST_TARGETS.get(name)
        rows.append(
            {
                "baseline": name,
                "seconds_per_iteration": seconds,
                "cpu_seconds_per_iteration": cpu_seconds,
                "update_seconds": float(np.median(update[name])),
                "ratio_vs_vpi": seconds / ref_wall,
                "cpu_ratio_vs_vpi": cpu_seconds / ref_cpu,
                "target": target,
                "within_target": None if target is None else bool(seconds / ref_wall <= target),
            }
        )
    return rows


def cost_table_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    lines = [
        "| baseline | wall s / iteration | CPU s / iteration | update s | × vpi (wall) | × vpi (CPU) | target |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        target = "—" if r["target"] is None else f"≤ {r['target']:.1f}× ({'ok' if r['within_target'] else 'over'})"
        lines.append(
            f"| {r['baseline']} | {r['seconds_per_iteration']:.3f} | {r['cpu_seconds_per_iteration']:.3f} "
            f"| {r['update_seconds']:.3f} | {r['ratio_vs_vpi']:.2f} | {r['cpu_ratio_vs_vpi']:.2f} | {target} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(cost_table_markdown(baseline_cost_table()))
