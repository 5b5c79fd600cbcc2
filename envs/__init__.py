"""Sparse-reward robot environments of the suite (gymnasium ≥ 1.0) and their RL info."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym

from .adapters import adapter_of
from .base import TaskEnv, coerce_config
from .car_nav import CAR_NAV_ID, CarNavConfig, CarNavEnv, car_task_spec
from .config_tools import ConfigError
from .highway_nav import HighwayNavEnv
from .highway_scene import HIGHWAY_NAV_ID, HighwayNavConfig, highway_task_spec
from .quad_trap import QUAD_TRAP_ID, QuadTrapConfig, QuadTrapEnv, quad_task_spec
from .seeding import ENV_SEEDING_SCHEMES, copy_seeds
from .task_spec import TaskSpec

__all__ = [
    "ENV_IDS", "ENV_SEEDING_SCHEMES", "CarNavConfig", "CarNavEnv", "EnvEntry", "HighwayNavConfig", "HighwayNavEnv",
    "QuadTrapConfig", "QuadTrapEnv",
    "check_env_id", "copy_seeds", "env_config_class", "env_summaries", "make_env", "make_vec", "register_envs",
    "task_spec_of",
]  # fmt: skip


@dataclass(frozen=True)
class EnvEntry:
    """One suite env. The config class has a ``max_episode_steps`` field; its default is the
    registered TimeLimit, so gymnasium's TimeLimit and the env's own step count agree.
    ``spec_of_config`` gives the TaskSpec without building an env (None: build the env)."""

    env_class: type[gym.Env]
    config_class: type
    summary: str
    spec_of_config: Callable[[Any], TaskSpec] | None = None

    @property
    def batched(self) -> bool:
        """True when ``make_vec`` can run the env as a numpy batch (``BatchedVecEnv``)."""
        return issubclass(self.env_class, TaskEnv)


_ENVS: dict[str, EnvEntry] = {
    CAR_NAV_ID: EnvEntry(CarNavEnv, CarNavConfig,
                         "differential-drive car to a goal among 6 boxes; 8-ray lidar; "
                         "+1000 goal, −400 crash or timeout; 300 steps", car_task_spec),
    QUAD_TRAP_ID: EnvEntry(QuadTrapEnv, QuadTrapConfig,
                           "planar quadrotor climbs through a gap to a goal past a +100 trap beside the start; "
                           "8 rays; +1000 goal, −400 crash or turnover; 400 steps", quad_task_spec),
    HIGHWAY_NAV_ID: EnvEntry(HighwayNavEnv, HighwayNavConfig,
                             "highway-env's kinematic-bicycle car to a goal pad around a block and 2 pillars; "
                             "8 rays; +1000 goal, −400 crash or timeout; 150 steps", highway_task_spec),
}
ENV_IDS: tuple[str, ...] = tuple(_ENVS)


def register_envs() -> None:
    """Register the suite's envs with gymnasium (idempotent; runs on import of this package)."""
    for env_id, entry in _ENVS.items():
        if env_id not in gym.envs.registry:
            cls = entry.env_class
            gym.register(id=env_id, entry_point=f"{cls.__module__}:{cls.__name__}",
                         max_episode_steps=entry.config_class().max_episode_steps)


def _unknown_id(env_id: str) -> ConfigError:
    return ConfigError(f"unknown env id {env_id!r}; pgbaselines ids: {', '.join(ENV_IDS)} "
                       "(any registered gymnasium id is also accepted)")


def make_env(env_id: str, config: Mapping[str, Any] | Any | None = None, **kwargs: Any) -> gym.Env:
    """One gymnasium env; for our ids the TimeLimit is set to the config's ``max_episode_steps``."""
    if (adapter := adapter_of(env_id)) is not None:  # a third-party env through its adapter (envs/adapters.py)
        return adapter.make(config, **kwargs)
    if env_id in _ENVS:
        cfg = coerce_config(_ENVS[env_id].config_class, config)
        return gym.make(env_id, max_episode_steps=cfg.max_episode_steps, config=cfg, **kwargs)
    if env_id not in gym.envs.registry:
        raise _unknown_id(env_id)
    if config is not None:
        raise ConfigError(f"config is only accepted for the pgbaselines ids ({', '.join(ENV_IDS)})")
    return gym.make(env_id, **kwargs)


def make_vec(env_id: str, n_envs: int, seed: int = 0, *, config: Mapping[str, Any] | Any | None = None,
             vectorize: Literal["batched", "dummy"] = "batched", seeds: Sequence[int] | None = None) -> Any:
    """An SB3 ``VecEnv`` of ``n_envs`` copies, copy i seeded ``seed + i`` at the first reset, or
    ``seeds[i]`` when ``seeds`` is given (one per copy; see ``copy_seeds``).

    Our numpy ids (CarNav, QuadTrap) give a ``BatchedVecEnv`` (Monitor-style ``info["episode"]``);
    with ``vectorize="dummy"`` — and for every other registered gymnasium id — an SB3 ``DummyVecEnv`` of
    ``Monitor(gymnasium.make(id))`` envs seeded like SB3's ``make_vec_env`` (action space seed + i).
    Both routes give identical trajectories for our ids. Unknown ids raise ``ConfigError``.
    """
    if env_id not in _ENVS and adapter_of(env_id) is None and env_id not in gym.envs.registry:
        raise _unknown_id(env_id)
    if vectorize not in ("batched", "dummy"):
        raise ConfigError(f"vectorize: {vectorize!r} is not valid; choose one of 'batched', 'dummy'")
    if n_envs < 1:
        raise ConfigError(f"n_envs: {n_envs!r} is not valid; need ≥ 1")
    per_copy = [seed + i for i in range(n_envs)] if seeds is None else [int(s) for s in seeds]
    if len(per_copy) != n_envs or any(s < 0 for s in per_copy):
        raise ConfigError(f"seeds: need {n_envs} seeds >= 0, one per copy, got {len(per_copy)}")
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    entry = _ENVS.get(env_id)
    if entry is not None and entry.batched and vectorize == "batched":
        from .vec import BatchedVecEnv

        venv = BatchedVecEnv(entry.env_class, n_envs, config)  # type: ignore[arg-type]
        venv.action_space.seed(per_copy[0])
    else:

        def factory(rank: int) -> Any:
            def make() -> gym.Env:
                env = Monitor(make_env(env_id, config))
                env.action_space.seed(per_copy[rank])
                return env

            return make

        venv = DummyVecEnv([factory(i) for i in range(n_envs)])
    venv.seed(per_copy[0])
    venv._seeds = list(per_copy)  # VecEnv.seed's list, applied at the next reset: one seed per copy
    return venv


def task_spec_of(env_id_or_env: Any) -> TaskSpec | None:
    """The TaskSpec of an env id (default config), a (wrapped) gymnasium env or a VecEnv; None
    for envs that do not provide one."""
    if isinstance(env_id_or_env, str):
        if (adapter := adapter_of(env_id_or_env)) is not None:  # envs/adapters.py
            return adapter.task_spec() if adapter.available else None
        entry = _ENVS.get(env_id_or_env)
        if entry is None:
            return None
        if entry.spec_of_config is not None:
            return entry.spec_of_config(entry.config_class())
        return entry.env_class().task_spec  # type: ignore[attr-defined]
    env = env_id_or_env
    spec = getattr(env, "task_spec", None)
    if isinstance(spec, TaskSpec):
        return spec
    if isinstance(env, gym.Env):
        try:  # a wrapper may carry it (an adapter's, envs/adapters.py), else the env itself
            spec = env.get_wrapper_attr("task_spec")
        except AttributeError:
            spec = None
        return spec if isinstance(spec, TaskSpec) else None
    if hasattr(env, "get_attr"):  # an SB3 VecEnv of single envs
        try:
            spec = env.get_attr("task_spec", indices=[0])[0]
        except AttributeError:
            return None
        return spec if isinstance(spec, TaskSpec) else None
    return None


def env_config_class(env_id: str) -> type | None:
    """The config dataclass of a suite env (None for other gymnasium ids, which take none)."""
    if (adapter := adapter_of(env_id)) is not None:  # envs/adapters.py
        return adapter.config_class
    entry = _ENVS.get(env_id)
    return entry.config_class if entry is not None else None


def env_summaries() -> dict[str, str]:
    """{env id: one-line summary} of the suite's envs, for ``pgbaselines list``."""
    return {env_id: entry.summary for env_id, entry in _ENVS.items()}


register_envs()


def check_env_id(env_id: str) -> None:
    """Our envs and any registered gymnasium id are valid; anything else is a ConfigError."""
    import gymnasium

    if (adapter := adapter_of(env_id)) is not None:  # envs/adapters.py: usable once its extra is installed
        adapter.check_available()
        return
    if env_id not in gymnasium.registry:
        ours = sorted(k for k in gymnasium.registry if k.startswith("pgbaselines/"))
        raise ConfigError(
            f"unknown env {env_id!r}; pgbaselines envs: {', '.join(ours) or '(none)'} "
            "(any registered gymnasium id also works)"
        )
