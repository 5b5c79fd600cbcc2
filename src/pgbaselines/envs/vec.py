"""Batched numpy VecEnvs: N copies of one task stepped at once behind SB3's ``VecEnv`` interface.

``BatchedVecEnv(CarNavEnv, 64)`` behaves exactly like SB3's ``DummyVecEnv`` of 64
``Monitor(gymnasium.make(...))`` single envs seeded ``seed + i`` — same observations (bit for bit),
rewards, dones and infos, including ``terminal_observation``, ``TimeLimit.truncated`` and
Monitor's ``episode`` = {"r", "l", "t"} at each episode end — but one numpy call handles all copies:
the single env is the same ``BatchCore`` with N = 1 (``pgbaselines.envs.base``), and each copy owns
its own ``np.random.Generator``, created and consumed as gymnasium's ``Env.np_random`` would be.

``car_nav_batch`` and ``quad_trap_batch`` are the tasks' registered ``vector_entry_point``s:
``gymnasium.make_vec(id, n)`` returns this SB3 ``VecEnv`` (the harness is SB3's), not a gymnasium
``VectorEnv``; ``pgbaselines.envs.make_vec`` adds the per-copy seeds.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from pgbaselines.core.config_tools import ConfigError

from .base import TaskEnv, coerce_config, render_rgb, step_infos
from .car_nav import CarNavEnv, CarNavV2Env
from .quad_trap import QuadTrapEnv
from .task_spec import TaskSpec

# Methods of the prototype env that would step or reset it instead of the batch.
_REFUSED_METHODS = frozenset({"reset", "step", "close"})


class BatchedVecEnv(VecEnv):
    """``n_envs`` copies of a ``TaskEnv`` subclass (CarNavEnv, QuadTrapEnv) in one numpy batch.

    Attribute access: ``get_attr(name)`` returns per-copy values for ``np_random``, ``state``
    (physical state, float64) and ``elapsed_steps``; any other name is read from one prototype
    single env built with the same config (``task_spec``, ``config``, ``render_mode``, spaces …) and
    repeated per copy. ``set_attr`` sets an attribute of that prototype, for all copies at once
    (the physics read only the frozen config). ``env_method`` calls a prototype method once per
    target copy; ``reset``/``step``/``close`` are refused — use the VecEnv's own.
    ``env_is_wrapped`` answers true for ``Monitor`` and ``TimeLimit``, whose behaviour this class
    reproduces.
    """

    def __init__(self, env_class: type[TaskEnv[Any]], n_envs: int,
                 config: Mapping[str, Any] | Any | None = None, render_mode: str | None = None) -> None:
        if n_envs < 1:
            raise ValueError("n_envs must be ≥ 1")
        self._proto = env_class(config, render_mode=render_mode)
        self.core = self._proto.core
        self._rngs: list[np.random.Generator | None] = [None] * n_envs
        self._state = np.zeros((self.core.state_dim, n_envs))
        self._elapsed = np.zeros(n_envs, dtype=np.int64)
        self._ep_return = np.zeros(n_envs)  # float64, summed like Monitor's Python floats
        self._has_reset = False
        self._actions = np.zeros((n_envs, 2))
        self._info_base = {"TimeLimit.truncated": False}
        super().__init__(n_envs, self._proto.observation_space, self._proto.action_space)
        # SB3's auto-reset: the step that ends an episode returns the reset observation (gymnasium's
        # name for it; gymnasium.make_vec warns about vector envs that do not say which they use)
        self.metadata["autoreset_mode"] = AutoresetMode.SAME_STEP
        self.t_start = time.time()  # Monitor's clock for info["episode"]["t"]

    # -- properties of the task -------------------------------------------------------------
    @property
    def task_spec(self) -> TaskSpec:
        return self.core.spec

    @property
    def config(self) -> Any:
        return self.core.config

    # -- VecEnv API -------------------------------------------------------------------------
    def _rng(self, i: int) -> np.random.Generator:
        rng = self._rngs[i]
        if rng is None:  # gymnasium's lazy, unseeded Env.np_random
            rng, _ = seeding.np_random()
            self._rngs[i] = rng
        return rng

    def reset(self) -> VecEnvObs:
        for i in range(self.num_envs):
            if self._seeds[i] is not None:
                self._rngs[i], _ = seeding.np_random(self._seeds[i])
            options = self._options[i] or None
            self._state[:, i] = self.core.initial_state(self._rng(i), options)
        self._elapsed[:] = 0
        self._ep_return[:] = 0.0
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        self._has_reset = True
        return self.core.observe(self._state)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if not self._has_reset:
            raise RuntimeError("call reset() before step()")
        core = self.core
        noise = core.draw_noise([self._rng(i) for i in range(self.num_envs)]) if core.noise_enabled else None
        self._elapsed += 1
        res = core.transition(self._state, self._actions, self._elapsed, noise)
        self._state = res.state
        self._ep_return += res.reward
        dones = res.terminated | res.truncated
        infos = step_infos(core.spec, res.outcome, res.timeout, self._info_base)
        if not dones.any():
            return core.observe(self._state), res.reward.astype(np.float32), dones, infos
        # Auto-reset: observe the N new states and the reset states of the finished copies in
        # one call, then swap the reset observations in.
        idx = np.flatnonzero(dones)
        starts = core.sample_starts([self._rng(i) for i in idx.tolist()])
        both = core.observe(np.concatenate((self._state, starts), axis=1))
        obs = both[: self.num_envs]
        terminal = obs[idx]  # a copy: the rows of obs are overwritten by the reset observations
        now = time.time()
        for j, i in enumerate(idx.tolist()):
            info = infos[i]
            info["TimeLimit.truncated"] = bool(res.truncated[i] and not res.terminated[i])
            info["episode"] = {"r": round(float(self._ep_return[i]), 6), "l": int(self._elapsed[i]),
                               "t": round(now - self.t_start, 6)}
            info["terminal_observation"] = terminal[j]
            self.reset_infos[i] = {}
        obs[idx] = both[self.num_envs :]
        self._state[:, idx] = starts
        self._elapsed[idx] = 0
        self._ep_return[idx] = 0.0
        return obs, res.reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self._proto.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None for _ in range(self.num_envs)]
        return [render_rgb(self.core, self._state[:, i]) for i in range(self.num_envs)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        return super().render(mode=mode)

    # -- attribute access ---------------------------------------------------------------------
    def _per_copy(self, name: str, i: int) -> Any:
        if name == "np_random":
            return self._rng(i)
        if name == "state":
            return self._state[: len(self.core.state_names), i].copy()
        if name == "elapsed_steps":
            return int(self._elapsed[i])
        return self._proto.get_wrapper_attr(name)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [self._per_copy(attr_name, i) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        targets = sorted(set(self._get_indices(indices)))
        if targets != list(range(self.num_envs)):
            raise ValueError("BatchedVecEnv copies share one prototype env: set_attr applies to all copies")
        setattr(self._proto, attr_name, value)
        if attr_name == "render_mode":
            self.render_mode = value

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        if method_name in _REFUSED_METHODS:
            raise ValueError(f"env_method({method_name!r}) would act on the prototype, not the batch; "
                             f"use the VecEnv's own {method_name}()")
        method = self._proto.get_wrapper_attr(method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        answer = wrapper_class in (Monitor, gym.wrappers.TimeLimit)
        return [answer for _ in self._get_indices(indices)]

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)


def batched_vec_env(env_class: type[TaskEnv[Any]], num_envs: int, *, config: Mapping[str, Any] | Any | None = None,
                    max_episode_steps: int | None = None, render_mode: str | None = None) -> BatchedVecEnv:
    """The batch as gymnasium's ``make_vec`` calls a vector entry point: ``max_episode_steps`` is
    the TimeLimit it passes (the registered one unless given), which a batch cannot cut shorter than
    the config's own time limit — set ``config={"max_episode_steps": M}`` and pass the same M."""
    cfg = coerce_config(env_class.config_class, config)
    if max_episode_steps is not None and max_episode_steps < cfg.max_episode_steps:
        raise ConfigError(f"max_episode_steps: {max_episode_steps} is shorter than the config's "
                          f"{cfg.max_episode_steps}; set config max_episode_steps and pass the same value")
    return BatchedVecEnv(env_class, num_envs, cfg, render_mode)


def car_nav_batch(num_envs: int, **kwargs: Any) -> BatchedVecEnv:
    """Vector entry point of pgbaselines/CarNav-v1 (keywords of ``batched_vec_env``)."""
    return batched_vec_env(CarNavEnv, num_envs, **kwargs)


def car_nav_v2_batch(num_envs: int, **kwargs: Any) -> BatchedVecEnv:
    """Vector entry point of pgbaselines/CarNav-v2 (keywords of ``batched_vec_env``)."""
    return batched_vec_env(CarNavV2Env, num_envs, **kwargs)


def quad_trap_batch(num_envs: int, **kwargs: Any) -> BatchedVecEnv:
    """Vector entry point of pgbaselines/QuadTrap-v1 (keywords of ``batched_vec_env``)."""
    return batched_vec_env(QuadTrapEnv, num_envs, **kwargs)
