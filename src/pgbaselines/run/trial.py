"""One trial: (env, baseline, seed) → a trained policy, its per-iteration metrics and a result.

A trial is a pure function of its ``TrialConfig``: it seeds Python, numpy and torch through
SB3 (``set_random_seed``), resets its env copies with ``sb3_copy_seeds(seed, n_envs,
env_seeding)``, runs on one torch thread, and evaluates on held-out seeds
``seed + eval.seed_offset + j`` (a stochastic evaluation's noise from its own generator,
``evaluation_rng``). Two runs of the same config write the same ``progress.csv`` numbers
(wall-time columns aside).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from pgbaselines.baselines import make_baseline
from pgbaselines.envs import make_vec
from pgbaselines.envs.seeding import evaluation_rng, sb3_copy_seeds
from pgbaselines.harness.evaluation import EvaluationEnv, evaluation_row
from pgbaselines.harness.obs_norm import NormalizedObservations
from pgbaselines.harness.ppo import BaselinePPO
from pgbaselines.run.config import PPOConfig, TrialConfig
from pgbaselines.run.store import CsvAppender, atomic_write_json
from pgbaselines.run.trial_config import ENV, HARNESS, POLICY, SB3

WALL_TIME_COLUMNS = ("time/wall_seconds", "train/update_seconds")


def evaluate_policy_outcomes(
    model: BaselinePPO, env_id: str, episodes: int, seed: int, env_config: Any, deterministic: bool = True,
    env: EvaluationEnv | None = None, rng: np.random.Generator | None = None,
) -> dict[str, float]:
    """Run ``episodes`` episodes (one per env copy, seeds ``seed + j``) with the policy and
    return outcome rates and the mean return. ``env``: the trial's evaluation env, reused across
    its evaluations (else one built and closed). Stochastic actions (not ``deterministic``) are
    drawn with the noise of ``rng`` (``sampled_actions``: SB3's distribution, clipped as its
    ``predict`` clips); without ``rng``, SB3's sample from torch's global generator (the
    training one)."""
    own = env is None
    evaluation = EvaluationEnv(env_id, env_config) if env is None else env
    act = (lambda obs: model.predict(obs, deterministic=deterministic)[0]) if deterministic or rng is None \
        else sampled_actions(model, rng)
    try:
        returns, lengths, final_infos = evaluation.episodes(range(seed, seed + episodes), act)
    finally:
        if own:
            evaluation.close()
    return evaluation_row(returns, lengths, final_infos)


def sampled_actions(model: BaselinePPO, rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
    """The policy's sampled actions with the noise from ``rng``: on a Box, μ(obs) + σ ε with one
    (copies, action dims) float32 draw of ε ~ N(0, 1) per step (as the vectorised engine draws a
    seed's), clipped to the bounds; on a Discrete space, one uniform per copy through the
    categorical's cumulative probabilities."""
    space = model.action_space
    if not isinstance(space, spaces.Box | spaces.Discrete):
        raise ValueError(f"stochastic evaluation needs a Box or Discrete action space, got {space}")

    def act(obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            dist = model.policy.get_distribution(model.policy.obs_to_tensor(obs)[0]).distribution
        if isinstance(space, spaces.Discrete):
            cumulative = np.cumsum(dist.probs.numpy(), axis=1)
            return (rng.random((len(cumulative), 1)) < cumulative).argmax(axis=1)
        mean, std = dist.mean.numpy(), dist.stddev.numpy()
        return np.clip(mean + std * rng.standard_normal(mean.shape, dtype=np.float32), space.low, space.high)

    return act


def policy_kwargs_of(ppo: PPOConfig) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` of a PPO config (also what a saved model is rebuilt with): its fields
    that go ``to=POLICY``."""
    activation = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU}[ppo.activation]
    policy_kwargs: dict[str, Any] = {"net_arch": list(ppo.net_arch), "activation_fn": activation}
    if ppo.log_std_init != 0.0:  # SB3's default; left out so the vpi == stock PPO check holds
        policy_kwargs["log_std_init"] = ppo.log_std_init
    if ppo.normalize_observations:
        policy_kwargs["features_extractor_class"] = NormalizedObservations
        policy_kwargs["features_extractor_kwargs"] = {"clip": ppo.obs_clip}
    return policy_kwargs


def model_kwargs(ppo: PPOConfig) -> dict[str, Any]:
    """``BaselinePPO`` keywords of a PPO config: every field that goes to SB3's ``PPO`` or to the
    harness under its own name, and the policy's. A field of no known destination is an error, so
    a new key reaches the model or fails here (``trial_config.SB3`` and the others)."""
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(ppo):
        to = f.metadata.get("to")
        if to in (SB3, HARNESS):
            kwargs[f.name] = getattr(ppo, f.name)
        elif to not in (POLICY, ENV):
            raise TypeError(f"PPOConfig.{f.name} names no destination (to=SB3, POLICY, ENV or HARNESS)")
    return {**kwargs, "policy_kwargs": policy_kwargs_of(ppo)}


def load_trial_model(trial: TrialConfig, path: Path, env: Any) -> BaselinePPO:
    """A trial's saved model, rebuilt from its config without unpickling anything in the file."""
    return BaselinePPO.load_without_pickles(path, env, policy_kwargs_of(trial.ppo), trial.ppo.clip_range)


def build_model(trial: TrialConfig, tensorboard_dir: Path | None = None) -> BaselinePPO:
    """The trial's model: its env copies (``n_envs``, per-copy seeds), its baseline and every PPO key."""
    seeds = sb3_copy_seeds(trial.seed, trial.ppo.n_envs, trial.env_seeding)
    env = make_vec(trial.env_id, trial.ppo.n_envs, config=trial.env_config, seeds=seeds)
    return BaselinePPO(
        "MlpPolicy",
        env,
        baseline=make_baseline(trial.baseline_class, trial.baseline_config),
        env_seeds=seeds,  # SB3's set_random_seed would reset them to seed + i
        **model_kwargs(trial.ppo),
        tensorboard_log=str(tensorboard_dir) if tensorboard_dir else None,
        seed=trial.seed,
        device="cpu",
        verbose=0,
    )


class TrialRecorder:
    """What a trial writes as it trains, the same under both engines: a ``progress.csv`` row per
    iteration, an ``eval.csv`` row per scheduled evaluation, ``result.json`` last."""

    def __init__(self, trial: TrialConfig, folder: Path, started: float,
                 on_evaluation: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.trial, self.folder, self.started, self.on_evaluation = trial, folder, started, on_evaluation
        self.progress = CsvAppender(folder / "progress.csv")
        self.evals = CsvAppender(folder / "eval.csv")
        self.iteration = 0
        self.last_eval: dict[str, float] = {}
        self.returns: list[float] = []

    def evaluation_due(self) -> bool:
        """Whether the iteration just recorded is followed by an evaluation."""
        every = self.trial.eval.every_iterations
        return self.iteration == self.trial.iterations or (every > 0 and self.iteration % every == 0)

    def record_iteration(self, metrics: dict[str, float]) -> None:
        self.iteration += 1
        self.progress.append({"iteration": self.iteration, **metrics,
                              "time/wall_seconds": time.perf_counter() - self.started})
        if not math.isnan(metrics.get("rollout/episode_return", math.nan)):
            self.returns.append(metrics["rollout/episode_return"])

    def record_evaluation(self, result: dict[str, float], timesteps: int) -> None:
        row = {"iteration": self.iteration, "timesteps": timesteps, **result}
        self.evals.append(row)
        self.last_eval = result
        if self.on_evaluation is not None:
            self.on_evaluation(row)

    def finish(self, timesteps: int, baseline_info: dict[str, Any], cell_seeds: int = 1) -> dict[str, Any]:
        """Write ``result.json``. A seed of a vectorised cell of ``cell_seeds`` seeds records its
        share of the cell's process time as ``wall_seconds`` (so that summing trials sums compute),
        and the cell's own wall time and size beside it."""
        wall = time.perf_counter() - self.started
        cell = {"cell_seeds": cell_seeds, "cell_wall_seconds": wall} if cell_seeds > 1 else {}
        result = {
            "env_id": self.trial.env_id,
            "baseline": self.trial.baseline,
            "seed": self.trial.seed,
            "digest": self.trial.digest(),
            "iterations": self.iteration,
            "timesteps": int(timesteps),
            "wall_seconds": wall / cell_seeds,
            **cell,
            "mean_training_return": float(np.mean(self.returns)) if self.returns else float("nan"),
            **{k.removeprefix("eval/"): v for k, v in self.last_eval.items()},
            "baseline_info": baseline_info,
        }
        atomic_write_json(self.folder / "result.json", result)
        return result


def run_trial(
    trial: TrialConfig, folder: Path, on_evaluation: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Train one trial into ``folder`` (already holding config.json) and write its files;
    ``result.json`` last. Returns the result. ``on_evaluation`` gets each eval.csv row as it is
    written (a tuning trial reports it to Optuna's pruner; an exception it raises ends the trial)."""
    th.set_num_threads(1)
    recorder = TrialRecorder(trial, folder, time.perf_counter(), on_evaluation)
    model = build_model(trial, folder / "tensorboard" if trial.tensorboard else None)
    evaluation = EvaluationEnv(trial.env_id, trial.env_config)

    def on_iteration(metrics: dict[str, float]) -> None:
        recorder.record_iteration(metrics)
        if recorder.evaluation_due():
            result = evaluate_policy_outcomes(
                model, trial.env_id, trial.eval.episodes, trial.seed + trial.eval.seed_offset,
                trial.env_config, trial.eval.deterministic, evaluation,
                evaluation_rng(trial.seed, recorder.iteration, trial.env_seeding),
            )
            recorder.record_evaluation(result, model.num_timesteps)

    model.iteration_listeners.append(on_iteration)
    try:
        model.learn(total_timesteps=trial.total_timesteps, tb_log_name="ppo", progress_bar=False)
    finally:
        evaluation.close()
    if trial.save_model:
        model.save(folder / "model.zip")
    return recorder.finish(model.num_timesteps, model.baseline.trial_info())
