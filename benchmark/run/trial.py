"""One trial: (env, baseline, seed) → a trained policy, its per-iteration metrics and a result.

A trial is a pure function of its ``TrialConfig``: it seeds Python, numpy and torch through
SB3 (``set_random_seed``), builds the env with per-copy seeds ``seed + i``, runs on one torch
thread, and evaluates on held-out seeds ``seed + eval.seed_offset + j``. Two runs of the same
config write the same ``progress.csv`` numbers (wall-time columns aside).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from pgbaselines.baselines import make_baseline
from pgbaselines.envs import make_vec
from pgbaselines.envs.outcomes import EPISODE_OUTCOMES, outcome_rates
from pgbaselines.harness.obs_norm import NormalizedObservations
from pgbaselines.harness.ppo import BaselinePPO
from pgbaselines.run.config import PPOConfig, TrialConfig
from pgbaselines.run.store import CsvAppender, atomic_write_json

WALL_TIME_COLUMNS = ("time/wall_seconds", "train/update_seconds")


def evaluate_policy_outcomes(
    model: BaselinePPO, env_id: str, episodes: int, seed: int, env_config: Any, deterministic: bool = True
) -> dict[str, float]:
    """Run ``episodes`` episodes (one per env copy, seeds ``seed + j``) with the policy and
    return outcome rates and the mean return. Uses no training RNG (deterministic actions)."""
    env = make_vec(env_id, episodes, seed=seed, config=env_config)
    obs = env.reset()
    finished = np.zeros(episodes, dtype=bool)
    returns = np.zeros(episodes)
    lengths = np.zeros(episodes)
    final_infos: list[dict[str, Any]] = [{} for _ in range(episodes)]
    while not finished.all():
        action, _ = model.predict(obs, deterministic=deterministic)
        obs, rewards, dones, infos = env.step(action)
        active = ~finished
        returns[active] += rewards[active]
        lengths[active] += 1
        for i in np.flatnonzero(active & dones):
            final_infos[i] = infos[i]
            finished[i] = True
    env.close()
    rates = outcome_rates(final_infos)
    out = {f"eval/{o.rate_column}": rates[o.name] for o in EPISODE_OUTCOMES}
    out["eval/return"] = float(returns.mean())
    out["eval/length"] = float(lengths.mean())
    return out


def policy_kwargs_of(ppo: PPOConfig) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` of a PPO config (also what a saved model is rebuilt with)."""
    activation = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU}[ppo.activation]
    policy_kwargs: dict[str, Any] = {"net_arch": list(ppo.net_arch), "activation_fn": activation}
    if ppo.log_std_init != 0.0:  # SB3's default; left out so the vpi == stock PPO check holds
        policy_kwargs["log_std_init"] = ppo.log_std_init
    if ppo.normalize_observations:
        policy_kwargs["features_extractor_class"] = NormalizedObservations
        policy_kwargs["features_extractor_kwargs"] = {"clip": ppo.obs_clip}
    return policy_kwargs


def load_trial_model(trial: TrialConfig, path: Path, env: Any) -> BaselinePPO:
    """A trial's saved model, rebuilt from its config without unpickling anything in the file."""
    return BaselinePPO.load_without_pickles(path, env, policy_kwargs_of(trial.ppo), trial.ppo.clip_range)


def build_model(trial: TrialConfig, tensorboard_dir: Path | None = None) -> BaselinePPO:
    ppo = trial.ppo
    env = make_vec(trial.env_id, ppo.n_envs, seed=trial.seed, config=trial.env_config)
    policy_kwargs = policy_kwargs_of(ppo)
    return BaselinePPO(
        "MlpPolicy",
        env,
        baseline=make_baseline(trial.baseline_class, trial.baseline_config),
        measure_pg_variance=ppo.measure_pg_variance,
        n_steps=ppo.n_steps,
        batch_size=ppo.batch_size,
        n_epochs=ppo.n_epochs,
        learning_rate=ppo.learning_rate,
        gamma=ppo.gamma,
        gae_lambda=ppo.gae_lambda,
        clip_range=ppo.clip_range,
        ent_coef=ppo.ent_coef,
        vf_coef=ppo.vf_coef,
        max_grad_norm=ppo.max_grad_norm,
        normalize_advantage=ppo.normalize_advantage,
        target_kl=ppo.target_kl,
        policy_kwargs=policy_kwargs,
        tensorboard_log=str(tensorboard_dir) if tensorboard_dir else None,
        seed=trial.seed,
        device="cpu",
        verbose=0,
    )


def run_trial(
    trial: TrialConfig, folder: Path, on_evaluation: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Train one trial into ``folder`` (already holding config.json) and write its files;
    ``result.json`` last. Returns the result. ``on_evaluation`` gets each eval.csv row as it is
    written (a tuning trial reports it to Optuna's pruner; an exception it raises ends the trial)."""
    th.set_num_threads(1)
    started = time.perf_counter()
    model = build_model(trial, folder / "tensorboard" if trial.tensorboard else None)
    progress = CsvAppender(folder / "progress.csv")
    evals = CsvAppender(folder / "eval.csv")
    state = {"iteration": 0, "last_eval": {}}
    returns: list[float] = []

    def on_iteration(metrics: dict[str, float]) -> None:
        state["iteration"] += 1
        it = state["iteration"]
        row = {"iteration": it, **metrics, "time/wall_seconds": time.perf_counter() - started}
        progress.append(row)
        if not math.isnan(metrics.get("rollout/episode_return", math.nan)):
            returns.append(metrics["rollout/episode_return"])
        every = trial.eval.every_iterations
        if it == trial.iterations or (every > 0 and it % every == 0):
            result = evaluate_policy_outcomes(
                model, trial.env_id, trial.eval.episodes, trial.seed + trial.eval.seed_offset,
                trial.env_config, trial.eval.deterministic,
            )
            row = {"iteration": it, "timesteps": model.num_timesteps, **result}
            evals.append(row)
            state["last_eval"] = result
            if on_evaluation is not None:
                on_evaluation(row)

    model.iteration_listeners.append(on_iteration)
    model.learn(total_timesteps=trial.total_timesteps, tb_log_name="ppo", progress_bar=False)
    if trial.save_model:
        model.save(folder / "model.zip")
    result = {
        "env_id": trial.env_id,
        "baseline": trial.baseline,
        "seed": trial.seed,
        "digest": trial.digest(),
        "iterations": state["iteration"],
        "timesteps": int(model.num_timesteps),
        "wall_seconds": time.perf_counter() - started,
        "mean_training_return": float(np.mean(returns)) if returns else float("nan"),
        **{k.removeprefix("eval/"): v for k, v in dict(state["last_eval"]).items()},
        "baseline_info": model.baseline.trial_info(),
    }
    atomic_write_json(folder / "result.json", result)
    return result
