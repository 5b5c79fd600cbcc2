"""What a run checks of an env before any trial starts: that it keeps gymnasium's API (``reset``
gives ``(obs, info)``, ``step`` five values, observations of the declared space), and that its
TaskSpec fits its observations and, for an adapted env, is the adapter's ``spec_of_config``.

An env nobody here wrote that breaks one of these would otherwise fail inside every trial with an
error that names neither the env nor the rule (``too many values to unpack``, an ``IndexError``
in the OC baseline), or run with a goal drawn where the env does not pay; here it is one
``ConfigError`` line naming the env and what must hold.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.core.errors import one_line

CHECK_SEED = 0  # the reset seed of the check (the trials reset with their own seeds later)


def _fits(space: Any, obs: Any) -> bool:
    shape = getattr(space, "shape", None)
    if shape is None:  # a Discrete-like space: let the space say
        return bool(space.contains(obs))
    return np.shape(obs) == tuple(shape)


# gymnasium ≥ 1.0: what each call returns, as text and as a tuple length (observation first, info dict last)
_RETURNS = {"reset": ("(observation, info dict)", 2), "step": ("(observation, reward, terminated, truncated, "
                                                                "info dict)", 5)}


def check_api(env_id: str, env: Any) -> None:
    """One seeded ``reset`` and one ``step`` of a sampled action, checked against gymnasium's API."""
    _checked_call(env_id, env, "reset", lambda: env.reset(seed=CHECK_SEED))
    _checked_call(env_id, env, "step", lambda: env.step(env.action_space.sample()))


def _checked_call(env_id: str, env: Any, name: str, call: Any) -> None:
    returns, size = _RETURNS[name]
    try:
        out = call()
    except Exception as err:
        raise ConfigError(f"env {env_id!r}: {name} raised {one_line(err)} (gymnasium ≥ 1.0: {name} returns "
                          f"{returns})") from None
    if not (isinstance(out, tuple) and len(out) == size and isinstance(out[-1], dict)):
        raise ConfigError(f"env {env_id!r}: {name} must return {returns} as gymnasium ≥ 1.0 does, "
                          f"got {_shape_of(out)}")
    if not _fits(env.observation_space, out[0]):
        raise ConfigError(f"env {env_id!r}: {name}'s observation has shape {np.shape(out[0])}, "
                          f"its observation space {env.observation_space}")


def check_task_spec(env_id: str, spec: Any, observation_space: Any, declared: Any = None) -> None:
    """``spec`` (the built env's TaskSpec) against the observations it describes, and against the
    adapter's ``declared`` TaskSpec of the same config (None: not an adapted env)."""
    if declared is not None and declared != spec:
        differing = [name for name in spec.__dataclass_fields__ if getattr(spec, name) != getattr(declared, name)]
        raise ConfigError(f"env {env_id!r}: the built env's task_spec differs from its adapter's "
                          f"spec_of_config(config) in {', '.join(differing)}; they must be equal "
                          "(the OC baseline and the report read the one, list and the maps the other)")
    shape = getattr(observation_space, "shape", None)
    if shape is None or len(shape) != 1:
        raise ConfigError(f"env {env_id!r}: a TaskSpec describes a flat observation vector, "
                          f"the observation space is {observation_space}")
    size = int(shape[0])
    if spec.observation_size and spec.observation_size != size:
        raise ConfigError(f"env {env_id!r}: its TaskSpec says observation_size {spec.observation_size}, "
                          f"the observation space has {size} entries")
    indices = {c.name: c.index for c in spec.state_components}
    if spec.n_rays:
        indices["last ray"] = spec.first_ray_index + spec.n_rays - 1
    outside = [f"{name}@{i}" for name, i in indices.items() if not 0 <= i < size]
    if outside:
        raise ConfigError(f"env {env_id!r}: TaskSpec indices {', '.join(outside)} are outside its "
                          f"observation of {size} entries (valid: 0…{size - 1})")


def _shape_of(value: Any) -> str:
    if isinstance(value, tuple):
        return f"a tuple of {len(value)} ({', '.join(type(v).__name__ for v in value)})"
    return type(value).__name__
