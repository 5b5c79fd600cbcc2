"""The states an experiment's initial policy visits, for V_oc's coverage figure (``acceptance.py``).

The untrained PPO policy of the suite's experiments is a Gaussian whose mean is ≈ 0 (SB3 scales
the output layer's initial weights by 0.01) and whose σ = e^log_std_init (the experiments'
ln 0.25), its samples clipped to the action box [−1, 1]. Its episodes are what PPO's exploration
sees first, the states where V_oc's guidance matters from the first update. ``probe_states``
plays ``episodes`` of them in the env (episode j seeded ``PROBE_SEED + j``, the random-policy
probe's seeds) and returns every visited state's OC components; ``probe_episodes`` keeps the
whole observations and the rewards too, for the acceptance figures on the states that matter
(doomed probe states, and V_oc against the Monte-Carlo return-to-go, ``Probe.returns_to_go``).

The env is built from its id with its default config; when that env's TaskSpec differs from the
one V_oc is built for (an env config changed the task), there is no probe (None) and the figure
says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pgbaselines.envs.task_spec import TaskSpec

PROBE_SEED = 200_000  # the random-policy probe's episode seeds: PROBE_SEED + j


@dataclass(frozen=True)
class Probe:
    """The initial policy's episodes: every visited non-terminal observation (N, obs_size), the
    reward of the step taken from it (N,) and its episode's index (N,)."""

    observations: np.ndarray
    rewards: np.ndarray
    episode: np.ndarray

    def returns_to_go(self, gamma: float) -> np.ndarray:
        """G_t = Σ_{i≥t} γ^{i−t} r_i within each episode (its last reward is its terminal or
        timeout reward; no bootstrap), γ per env step."""
        out = np.empty(len(self.rewards))
        acc, last = 0.0, None
        for i in range(len(self.rewards) - 1, -1, -1):
            if self.episode[i] != last:
                acc, last = 0.0, self.episode[i]
            acc = self.rewards[i] + gamma * acc
            out[i] = acc
        return out


def probe_episodes(task: TaskSpec, episodes: int, sigma: float, seed: int = PROBE_SEED) -> Probe | None:
    """``episodes`` episodes of the N(0, σ²) policy (actions clipped to [−1, 1]), or None when
    ``task.env_id`` is neither a registered env nor an adapted one (``envs/adapters.py``) or its
    default TaskSpec is not ``task``."""
    from pgbaselines.core.config_tools import ConfigError
    from pgbaselines.envs import make_env, task_spec_of

    if episodes <= 0:
        return None
    try:
        env = make_env(task.env_id)
    except ConfigError:  # an unknown id: a hand-made TaskSpec of no env
        return None
    try:
        if task_spec_of(env) != task:
            return None
        rng = np.random.default_rng(seed)
        low, high = env.action_space.low, env.action_space.high
        obs_rows, rewards, index = [], [], []
        for j in range(episodes):
            obs, _ = env.reset(seed=seed + j)
            done = False
            while not done:
                obs_rows.append(np.asarray(obs, dtype=np.float64))
                action = np.clip(sigma * rng.standard_normal(low.shape), -1.0, 1.0)
                # an action box other than [−1, 1]: the unit box mapped onto it
                action = low + (action + 1.0) * 0.5 * (high - low)
                obs, reward, terminated, truncated, _ = env.step(action.astype(env.action_space.dtype))
                rewards.append(float(reward))
                index.append(j)
                done = bool(terminated or truncated)
        # the state after a terminal step is not one V_oc is asked about: never recorded
        return Probe(np.stack(obs_rows), np.array(rewards), np.array(index))
    finally:
        env.close()


def probe_states(task: TaskSpec, obs_indices: tuple[int, ...], episodes: int, sigma: float,
                 seed: int = PROBE_SEED) -> np.ndarray | None:
    """OC states (N, len(obs_indices)) visited by ``probe_episodes`` (None where it is None)."""
    probe = probe_episodes(task, episodes, sigma, seed)
    return None if probe is None else probe.observations[:, list(obs_indices)]
