"""Sparse-reward robot environments of the suite (gymnasium ≥ 1.0) and their RL info.

gymnasium's registry is the one registry: each suite env is registered under the ``pgbaselines``
namespace with its class as ``entry_point`` and, for the numpy tasks, its batched core as
``vector_entry_point`` (``pgbaselines.envs.vec``). What the suite reads besides gymnasium's API
lives on the registered class (``SuiteEnv`` below), so there is no second table to keep in step.

``gymnasium.make_vec(id, n, vectorization_mode="vector_entry_point")`` on a numpy task returns the
suite's ``BatchedVecEnv``, an SB3 ``VecEnv`` (SB3-style same-step auto-reset), not a gymnasium
``VectorEnv``: the harness is SB3's, and the batch reproduces SB3's ``DummyVecEnv`` bit for bit.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, Literal, Protocol

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec, load_env_creator

from pgbaselines.core.config_tools import ConfigError

from . import adapters as _adapter_registry
from .adapters import SUITE_NAMESPACE, adapter_of
from .base import coerce_config
from .car_nav import CAR_NAV_ID, CAR_NAV_V2_ID, CarNavConfig, CarNavEnv, CarNavV2Config, CarNavV2Env
from .highway_nav import HighwayNavEnv
from .highway_scene import HIGHWAY_NAV_ID, HighwayNavConfig
from .quad_trap import QUAD_TRAP_ID, QuadTrapConfig, QuadTrapEnv
from .seeding import ENV_SEEDING_SCHEMES, copy_seeds
from .task_spec import TaskSpec

__all__ = [
    "ENV_IDS", "ENV_SEEDING_SCHEMES", "NAMESPACE", "CarNavConfig", "CarNavEnv", "CarNavV2Config", "CarNavV2Env",
    "HighwayNavConfig", "HighwayNavEnv",
    "QuadTrapConfig", "QuadTrapEnv", "SuiteEnv",
    "check_env_id", "copy_seeds", "env_config_class", "env_summaries", "has_batched_core", "make_env", "make_vec",
    "register_envs", "reseed_copies",
    "suite_env_class", "task_spec_of",
]  # fmt: skip

NAMESPACE = SUITE_NAMESPACE  # gymnasium namespace of the suite's ids: "pgbaselines/CarNav-v1"


class SuiteEnv(Protocol):
    """What a class registered under ``pgbaselines/`` provides besides gymnasium's API: its config
    dataclass (a ``max_episode_steps`` field whose default is the registered TimeLimit, so
    gymnasium's TimeLimit and the env's own step count agree), a one-line summary for
    ``pgbaselines list``, and the TaskSpec of a config without building an env."""

    config_class: ClassVar[type]
    summary: ClassVar[str]
    spec_of_config: ClassVar[Callable[[Any], TaskSpec]]


def _register(env_id: str, env_class: type, vector_entry_point: str | None = None) -> None:
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point=f"{env_class.__module__}:{env_class.__name__}",
                     vector_entry_point=vector_entry_point,
                     max_episode_steps=env_class.config_class().max_episode_steps)  # type: ignore[attr-defined]


def register_envs() -> None:
    """Register the suite's envs with gymnasium (idempotent; runs on import of this package)."""
    _register(CAR_NAV_ID, CarNavEnv, "pgbaselines.envs.vec:car_nav_batch")
    _register(CAR_NAV_V2_ID, CarNavV2Env, "pgbaselines.envs.vec:car_nav_v2_batch")
    _register(QUAD_TRAP_ID, QuadTrapEnv, "pgbaselines.envs.vec:quad_trap_batch")
    _register(HIGHWAY_NAV_ID, HighwayNavEnv)  # highway-env's vehicle steps one env at a time


register_envs()
ENV_IDS: tuple[str, ...] = tuple(i for i, s in gym.registry.items() if s.namespace == NAMESPACE)


def check_env_id(env_id: str) -> EnvSpec | None:
    """The registered spec of ``env_id`` (ours or any gymnasium id), or None for an id an adapter
    serves (``envs/adapters.py``; its optional extra must be installed); anything else is the one
    unknown-id ``ConfigError``, naming the close matches."""
    if isinstance(env_id, str) and (adapter := adapter_of(env_id)) is not None:
        adapter.check_available()
        return None
    spec = _registered_spec(env_id) if isinstance(env_id, str) else None
    if spec is not None:
        return spec
    adapted = list(_adapter_registry.adapters())
    close = difflib.get_close_matches(str(env_id).rpartition(":")[2], [*adapted, *gym.registry], n=3)
    hint = f"did you mean {', '.join(close)}? " if close else ""
    raise ConfigError(f"unknown env id {env_id!r}; {hint}pgbaselines ids: {', '.join(ENV_IDS)}; "
                      f"adapted ids: {', '.join(adapted) or 'none'} (any registered gymnasium id is also accepted, "
                      "and module:EnvId imports the module that registers EnvId, as gymnasium.make does)")


def _registered_spec(env_id: str) -> EnvSpec | None:
    """gymnasium's spec of ``env_id``; in gymnasium's ``module:EnvId`` form the module is imported
    first (it registers ``EnvId`` on import: a package's envs that nobody imported yet)."""
    module, _, name = env_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except ImportError as err:
            raise ConfigError(f"env id {env_id!r}: cannot import module {module!r} ({err}); "
                              "give module:EnvId with an installed module that registers EnvId") from None
    return gym.registry.get(name)


def suite_env_class(env_id: str) -> type[SuiteEnv] | None:
    """The class a ``pgbaselines/`` id is registered with (None for other or unknown ids)."""
    spec = _registered_spec(env_id)
    if spec is None or spec.namespace != NAMESPACE:
        return None
    creator = spec.entry_point if callable(spec.entry_point) else load_env_creator(str(spec.entry_point))
    missing = [a for a in SuiteEnv.__annotations__ if not hasattr(creator, a)]
    if missing:
        raise TypeError(f"{env_id}: the registered entry point has no {', '.join(missing)}")
    return creator  # type: ignore[return-value]


def _env_kwargs(env_id: str, config: Mapping[str, Any] | Any | None) -> dict[str, Any]:
    """``gym.make``/``gym.make_vec`` keywords: our ids take the config and its time limit."""
    spec = check_env_id(env_id)
    cls = None if spec is None else suite_env_class(spec.id)
    if cls is None:
        if config is not None:
            raise ConfigError(f"config is only accepted for the pgbaselines ids ({', '.join(ENV_IDS)})")
        return {}
    cfg = coerce_config(cls.config_class, config)
    return {"config": cfg, "max_episode_steps": cfg.max_episode_steps}


def make_env(env_id: str, config: Mapping[str, Any] | Any | None = None, **kwargs: Any) -> gym.Env:
    """One gymnasium env; for our ids the TimeLimit is set to the config's ``max_episode_steps``."""
    if (adapter := adapter_of(env_id)) is not None:  # a third-party env through its adapter (envs/adapters.py)
        return adapter.make(config, **kwargs)
    return gym.make(env_id, **_env_kwargs(env_id, config), **kwargs)


def has_batched_core(env_id: str) -> bool:
    """Whether ``make_vec`` steps all copies of ``env_id`` as one array (the suite's numpy tasks)
    rather than building one env per copy. Other ids' vector entry points (CartPole's) give
    gymnasium VectorEnvs, which SB3 cannot drive, so they count as copy by copy."""
    spec = check_env_id(env_id)
    return spec is not None and spec.namespace == NAMESPACE and bool(spec.vector_entry_point)


def make_vec(env_id: str, n_envs: int, seed: int = 0, *, config: Mapping[str, Any] | Any | None = None,
             vectorize: Literal["batched", "dummy"] = "batched", seeds: Sequence[int] | None = None) -> Any:
    """An SB3 ``VecEnv`` of ``n_envs`` copies, copy i seeded ``seed + i`` at the first reset, or
    ``seeds[i]`` when ``seeds`` is given (one per copy; see ``copy_seeds``).

    Our numpy ids (CarNav, QuadTrap) give gymnasium's vector entry point, a ``BatchedVecEnv``
    (Monitor-style ``info["episode"]``); with ``vectorize="dummy"`` — and for every other registered
    gymnasium id — an SB3 ``DummyVecEnv`` of ``Monitor(gymnasium.make(id))`` envs seeded like SB3's
    ``make_vec_env`` (action space seed + i). Both routes give identical trajectories for our ids.
    Unknown ids raise ``ConfigError``.
    """
    spec = check_env_id(env_id)
    if vectorize not in ("batched", "dummy"):
        raise ConfigError(f"vectorize: {vectorize!r} is not valid; choose one of 'batched', 'dummy'")
    if n_envs < 1:
        raise ConfigError(f"n_envs: {n_envs!r} is not valid; need ≥ 1")
    per_copy = [seed + i for i in range(n_envs)] if seeds is None else [int(s) for s in seeds]
    if len(per_copy) != n_envs or any(s < 0 for s in per_copy):
        raise ConfigError(f"seeds: need {n_envs} seeds >= 0, one per copy, got {len(per_copy)}")
    adapted = spec is None  # a third-party env: its adapter builds each copy (make_env)
    kwargs = {} if adapted else _env_kwargs(env_id, config)
    if vectorize == "batched" and has_batched_core(env_id):
        venv = gym.make_vec(env_id, n_envs, vectorization_mode="vector_entry_point", **kwargs)
        venv.action_space.seed(per_copy[0])
    else:
        from stable_baselines3.common.monitor import Monitor
        from stable_baselines3.common.vec_env import DummyVecEnv

        def factory(rank: int) -> Any:
            def make() -> gym.Env:
                env = Monitor(make_env(env_id, config) if adapted else gym.make(env_id, **kwargs))
                env.action_space.seed(per_copy[rank])
                return env

            return make

        venv = DummyVecEnv([factory(i) for i in range(n_envs)])
    venv.seed(per_copy[0])
    reseed_copies(venv, per_copy)
    return venv


def reseed_copies(venv: Any, seeds: Sequence[int]) -> None:
    """Copy i of the SB3 ``VecEnv`` is reset with ``seeds[i]`` at its next reset: ``VecEnv.seed``'s
    list, set per copy (``seed`` gives only consecutive seeds). A reseeded copy starts the episode
    a freshly built copy with that seed would (``tests/harness/test_evaluation.py``)."""
    if len(seeds) != venv.num_envs:
        raise ConfigError(f"seeds: need {venv.num_envs}, one per copy, got {len(seeds)}")
    while hasattr(venv, "venv"):  # a VecEnvWrapper: the wrapped VecEnv resets the copies
        venv = venv.venv
    venv._seeds = [int(s) for s in seeds]


def task_spec_of(env_id_or_env: Any) -> TaskSpec | None:
    """The TaskSpec of an env id (default config), a (wrapped) gymnasium env or a VecEnv; None
    for envs that do not provide one."""
    if isinstance(env_id_or_env, str):
        if (adapter := adapter_of(env_id_or_env)) is not None:  # envs/adapters.py
            return adapter.task_spec() if adapter.available else None
        cls = suite_env_class(env_id_or_env)
        return None if cls is None else cls.spec_of_config(cls.config_class())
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
    cls = suite_env_class(env_id)
    return None if cls is None else cls.config_class


def env_summaries() -> dict[str, str]:
    """{env id: one-line summary} of the suite's envs, for ``pgbaselines list``."""
    return {env_id: cls.summary for env_id in ENV_IDS if (cls := suite_env_class(env_id)) is not None}
