"""Q-Prop's replay plumbing on SB3's ``ReplayBuffer``: feeding it from each on-policy rollout,
and its state for saving and resuming (plain arrays, nothing pickled)."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

from pgbaselines.baselines.base import FLOAT32_BYTES, MemoryRequest, Rollout

_REPLAY_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def replay_bytes(buffer_size: int, request: MemoryRequest) -> int:
    """Resident bytes of one seed's SB3 ``ReplayBuffer`` at the end of its trial: the rows the
    trial fills (SB3 allocates ``buffer_size // n_envs`` rows of zeros, and the kernel backs
    only the pages written), each with the observation and next observation, the action (float32)
    and the reward, done and timeout flags (float32)."""
    rows = min(max(buffer_size // request.n_envs, 1), request.iterations * request.n_steps)
    per_transition = 2 * request.obs_dim * request.obs_itemsize + FLOAT32_BYTES * (request.act_dim + 3)
    return rows * request.n_envs * per_transition


def replay_state(replay: ReplayBuffer) -> dict[str, Any]:
    """The filled part of an SB3 ``ReplayBuffer`` (arrays copied) and its write position."""
    n = replay.buffer_size if replay.full else replay.pos
    state: dict[str, Any] = {name: getattr(replay, name)[:n].copy() for name in _REPLAY_ARRAYS}
    state.update(pos=int(replay.pos), full=bool(replay.full), buffer_size=int(replay.buffer_size))
    return state


def load_replay_state(replay: ReplayBuffer, state: dict[str, Any]) -> None:
    """Restore a saved replay buffer. With the same layout (capacity × n_envs) it is restored
    exactly; a model loaded onto a different number of envs (e.g. an evaluation env) gets the
    saved transitions regrouped into its own layout (uniform replay does not care about order;
    transitions beyond the new capacity are dropped)."""
    saved_envs = state[_REPLAY_ARRAYS[0]].shape[1] if state[_REPLAY_ARRAYS[0]].ndim > 1 else 1
    if state["buffer_size"] == replay.buffer_size and saved_envs == replay.n_envs:
        for name in _REPLAY_ARRAYS:
            saved = state[name]
            getattr(replay, name)[: len(saved)] = saved
        replay.pos, replay.full = state["pos"], state["full"]
        return
    flat = {name: state[name].reshape(-1, *state[name].shape[2:]) for name in _REPLAY_ARRAYS}
    rows = min(len(flat[_REPLAY_ARRAYS[0]]) // replay.n_envs, replay.buffer_size)
    for name in _REPLAY_ARRAYS:
        target = getattr(replay, name)
        target[:rows] = flat[name][: rows * replay.n_envs].reshape(rows, replay.n_envs, *target.shape[2:])
    replay.full = rows == replay.buffer_size
    replay.pos = 0 if replay.full else rows


def feed_replay(replay: ReplayBuffer, rollout: Rollout) -> None:
    """Every env step of ``rollout`` into ``replay``, in order, as an SB3 callback fed during the
    collection would have: the observation the action was taken in, the *unclipped* policy
    sample, the env's own reward (before SB3's time-out bootstrap, ``rewards_at_truncation``),
    and the true next state (``final_observations`` at an episode end); an end by the time limit
    (``truncations``) is marked a timeout."""
    rewards = rollout.rewards_at_truncation(None)
    n_steps = rollout.n_steps
    for step in range(n_steps):
        last = step == n_steps - 1
        next_obs = np.array(rollout.last_observations if last else rollout.observations[step + 1], copy=True)
        dones = np.asarray(rollout.last_dones if last else rollout.episode_starts[step + 1]).astype(bool)
        infos: list[dict[str, Any]] = [{} for _ in range(rollout.n_envs)]
        for env in np.flatnonzero(dones).tolist():
            final = rollout.final_observations.get((step, env))
            if final is not None:
                next_obs[env] = final
            if (step, env) in rollout.truncations:
                infos[env]["TimeLimit.truncated"] = True
        replay.add(np.asarray(rollout.observations[step]), next_obs, np.asarray(rollout.actions[step]),
                   rewards[step], dones, infos)
