"""The states an experiment's initial policy visits, for V_oc's coverage figure (``acceptance.py``).

The untrained PPO policy of the suite's experiments is a Gaussian whose mean is ≈ 0 (SB3 scales
the output layer's initial weights by 0.01) and whose σ = e^log_std_init (the experiments'
ln 0.25), its samples clipped to the action box [−1, 1]. Its episodes are what PPO's exploration
sees first, the states where V_oc's guidance matters from the first update. ``probe_states``
plays ``episodes`` of them in the env (episode j seeded ``PROBE_SEED + j``, the random-policy
probe's seeds) and returns every visited state's OC components.

The env is built from its id with its default config; when that env's TaskSpec differs from the
one V_oc is built for (an env config changed the task), there is no probe (None) and the figure
says so.
"""

from __future__ import annotations

import numpy as np

from pgbaselines.envs.task_spec import TaskSpec

PROBE_SEED = 200_000  # the random-policy probe's episode seeds: PROBE_SEED + j


def probe_states(task: TaskSpec, obs_indices: tuple[int, ...], episodes: int, sigma: float,
                 seed: int = PROBE_SEED) -> np.ndarray | None:
    """OC states (N, len(obs_indices)) visited by ``episodes`` episodes of the N(0, σ²) policy
    (actions clipped to [−1, 1]), or None when ``task.env_id`` is neither a registered env nor an
    adapted one (``envs/adapters.py``) or its default TaskSpec is not ``task``."""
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
        visited = []
        for j in range(episodes):
            obs, _ = env.reset(seed=seed + j)
            visited.append(np.asarray(obs, dtype=np.float64)[list(obs_indices)])
            done = False
            while not done:
                action = np.clip(sigma * rng.standard_normal(low.shape), -1.0, 1.0)
                # an action box other than [−1, 1]: the unit box mapped onto it
                action = low + (action + 1.0) * 0.5 * (high - low)
                obs, _, terminated, truncated, _ = env.step(action.astype(env.action_space.dtype))
                done = bool(terminated or truncated)
                if not done:  # the state after a terminal step is not one V_oc is asked about
                    visited.append(np.asarray(obs, dtype=np.float64)[list(obs_indices)])
        return np.stack(visited)
    finally:
        env.close()
