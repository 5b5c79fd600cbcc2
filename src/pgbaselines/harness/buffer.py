"""What the harness adds to SB3's rollout collection: a rollout buffer that keeps the bootstrap
values and tags minibatches with their indices, and a callback that records the episodes the
time limit cut (their true final observation and the env's own reward)."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from pgbaselines.baselines.base import TimeLimitEnd
from pgbaselines.envs.task_spec import TaskSpec


class IndexedRolloutBufferSamples(NamedTuple):
    """SB3's ``RolloutBufferSamples`` plus the flat sample indices of the minibatch."""

    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    indices: np.ndarray


class BaselineRolloutBuffer(RolloutBuffer):
    """SB3's rollout buffer that also keeps what a baseline needs to redo GAE with its own
    values (the bootstrap values and dones after the last step) and tags minibatches with
    their indices into the flattened buffer."""

    last_values: np.ndarray
    last_dones: np.ndarray

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        super().compute_returns_and_advantage(last_values, dones)
        self.last_values = last_values.clone().cpu().numpy().flatten()
        self.last_dones = np.asarray(dones).copy()

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> IndexedRolloutBufferSamples:  # type: ignore[override]
        return IndexedRolloutBufferSamples(*super()._get_samples(batch_inds, env), indices=batch_inds)


class TimeLimitRecorder(BaseCallback):
    """Records, per rollout, the episodes the time limit cut: their final observation and the
    env's reward of that step, keyed (buffer step, env). SB3 adds γ V^π(final) to that reward
    after the callbacks run (``collect_rollouts``), so ``on_step`` still sees the env's own.
    ``finals`` holds the final observation of every episode end (``Rollout.final_observations``)."""

    def __init__(self) -> None:
        super().__init__()
        self.ends: dict[tuple[int, int], TimeLimitEnd] = {}
        self.finals: dict[tuple[int, int], np.ndarray] = {}

    def _on_rollout_start(self) -> None:
        self.ends = {}
        self.finals = {}

    def _on_step(self) -> bool:
        step = int(self.model.rollout_buffer.pos)
        rewards = self.locals["rewards"]
        for env, (done, info) in enumerate(zip(self.locals["dones"], self.locals["infos"], strict=True)):
            final = info.get("terminal_observation")
            if done and final is not None:
                self.finals[(step, env)] = np.array(final, copy=True)
            if done and final is not None and info.get("TimeLimit.truncated", False):
                self.ends[(step, env)] = TimeLimitEnd(np.array(final, copy=True), float(rewards[env]))
        return True


def task_spec_of_vec_env(env: VecEnv | None) -> TaskSpec | None:
    if env is None:
        return None
    try:
        spec = env.get_attr("task_spec", [0])[0]
    except AttributeError:
        return None
    return spec if isinstance(spec, TaskSpec) else None
