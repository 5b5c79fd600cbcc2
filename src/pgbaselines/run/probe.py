"""Outcome rates of an experiment's *initial* policy: what PPO's exploration finds before learning.

The probe builds the untrained ``BaselinePPO`` of a trial exactly as the runner would (same
network, same initial log σ, same observation normalisation) and samples its stochastic actions
for N episodes, one per env copy (seeds ``seed + j``). A task on which the initial policy never
reaches the goal cannot be learned by any baseline that only reweights what exploration finds.
A task with a batched core runs all N copies as one array; an env built copy by copy runs them
``PROBE_CHUNK`` copies at a time, so that memory stays bounded (each PointMaze copy holds its own
MuJoCo model and data: 1,000 at once may not fit in memory). The chunk's copies are built once
and reseeded for the next chunk (a reset with a seed starts an episode afresh: gymnasium's
``Env.reset`` contract), since building a MuJoCo copy costs far more than its 300-step episode.

On an env that counts wall contacts without ending the episode (PointMaze, ``envs/outcomes.py``)
the probe also gives ``wall_contact``, the fraction of episodes that touched a wall on at least
one step, and ``wall_contact_steps``, the mean number of such steps per episode; on every other
env these keys are absent.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs.outcomes import EPISODE_OUTCOMES, WALL_CONTACT_KEY, WALL_CONTACT_STEPS_KEY, wall_contact_rates
from pgbaselines.run.config import Experiment, TrialConfig

PROBE_SEED = 200_000  # episode seeds of the probe: PROBE_SEED + j, disjoint from training and evaluation
OUTCOMES = tuple(o.label for o in EPISODE_OUTCOMES)  # the probe's keys: goal, trap, collision, timeout
CONTACTS = (WALL_CONTACT_KEY, WALL_CONTACT_STEPS_KEY)  # the probe's keys on an env that counts wall contacts


def probe_trial(experiment: Experiment, env_id: str, baseline: str = "vpi") -> TrialConfig:
    """The seed-0 trial of ``baseline`` on ``env_id`` in ``experiment``."""
    base = dataclasses.replace(experiment, envs=(env_id,), baselines=(baseline,), seeds=(0,), selection={})
    return base.trials()[0]


MAX_EPISODES = 100_000  # the probe runs them as vectorised envs of one copy per episode
PROBE_CHUNK = 100  # copies built at once for an env without a batched core


def random_policy_outcomes(trial: TrialConfig, episodes: int, seed: int = PROBE_SEED) -> dict[str, float]:
    """{goal, trap, collision, timeout, other, return, length, episodes} of the trial's untrained
    stochastic policy, and the wall contacts (``CONTACTS``) on an env that counts them."""
    if not 1 <= episodes <= MAX_EPISODES:
        raise ConfigError(f"--random-episodes (random_episodes) must lie in [1, {MAX_EPISODES}], got {episodes}")
    import torch as th

    from pgbaselines.envs import has_batched_core
    from pgbaselines.harness.evaluation import EvaluationEnv, evaluation_row
    from pgbaselines.run.trial import build_model

    th.set_num_threads(1)
    model = build_model(dataclasses.replace(trial, tensorboard=False))
    # episodes as in run.trial.evaluate_policy_outcomes (one copy each, seeded seed + j), keeping
    # the final infos for the wall contacts
    size = episodes if has_batched_core(trial.env_id) else PROBE_CHUNK
    returns, lengths, final_infos = [], [], []
    env = EvaluationEnv(trial.env_id, trial.env_config)  # a chunk's copies are reseeded for the next
    try:
        for start in range(0, episodes, size):  # episode j is seeded seed + j whatever the chunk
            chunk = env.episodes(range(seed + start, seed + min(start + size, episodes)),
                                 lambda obs: model.predict(obs, deterministic=False)[0])
            returns.append(chunk[0])
            lengths.append(chunk[1])
            final_infos += chunk[2]
    finally:
        env.close()
    rates = evaluation_row(np.concatenate(returns), np.concatenate(lengths), final_infos)
    out = {o.label: rates[f"eval/{o.rate_column}"] for o in EPISODE_OUTCOMES}
    # episodes that ended in none of these (another env's own termination)
    out["other"] = max(0.0, 1.0 - sum(out[k] for k in OUTCOMES))
    out["return"] = rates["eval/return"]
    out["length"] = rates["eval/length"]
    out["episodes"] = float(episodes)
    out |= wall_contact_rates(final_infos)
    return out
