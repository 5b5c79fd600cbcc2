"""The ray convention of the TaskSpec: ``TaskSpec.ray_angles`` is the envs' own sensor fan."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pgbaselines.envs import ENV_IDS, make_env, task_spec_of
from pgbaselines.envs.base import TaskEnv
from pgbaselines.envs.geometry import RayCaster


def _env_readings(env: object, state: np.ndarray) -> np.ndarray:
    """The env's own ray readings [m] (n_rays,) at a physical state (float64)."""
    if isinstance(env, TaskEnv):
        full = env.core.state_from_components(dict(zip(env.core.state_names, state.tolist(), strict=True)))
        return env.core.rays(full[:, None])[:, 0]
    return env.rays(state)  # type: ignore[attr-defined]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_ray_angles_are_the_casters_rays(env_id: str) -> None:
    env = make_env(env_id).unwrapped
    spec = env.task_spec
    caster = RayCaster(spec.obstacles, spec.map_bounds, spec.ray_max_range)
    i, j = spec.position_indices
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        state = env.state
        angles = spec.ray_angles(state)
        assert angles.shape == (spec.n_rays,)
        np.testing.assert_allclose(spec.ray_angles(obs[None])[0], angles, rtol=0, atol=1e-6)  # float32 obs
        ours = caster.cast(state[[i, j]][None], angles[None])[0]
        np.testing.assert_allclose(ours, _env_readings(env, state), rtol=0, atol=1e-9)
        # the observation holds the same readings where ray_readings says (float32, clipped)
        np.testing.assert_allclose(spec.ray_readings(obs), ours.astype(np.float32), rtol=1e-6, atol=1e-6)


def test_ray_convention_is_typed_and_not_in_extra() -> None:
    for env_id in ENV_IDS:
        spec = task_spec_of(env_id)
        assert spec is not None and spec.ray_heading_index is not None
        assert not {k for k, _ in spec.extra} & {"ray_heading_index", "ray_heading_sign", "ray_first_index"}
        assert spec.first_ray_index == len(spec.state_components)
        assert spec.state_components[spec.ray_heading_index].unit == "rad"
    assert task_spec_of("pgbaselines/QuadTrap-v1").ray_heading_sign == -1  # type: ignore[union-attr]


def test_ray_convention_is_validated() -> None:
    spec = task_spec_of("pgbaselines/CarNav-v1")
    assert spec is not None
    with pytest.raises(ValueError, match="not the index of an angle"):
        dataclasses.replace(spec, ray_heading_index=0)  # x [m] is no heading
    with pytest.raises(ValueError, match="ray_heading_sign"):
        dataclasses.replace(spec, ray_heading_sign=2)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="overlap the state components"):
        dataclasses.replace(spec, ray_first_index=3)
    with pytest.raises(ValueError, match="do not fit"):
        dataclasses.replace(spec, ray_first_index=6)
    with pytest.raises(ValueError, match="declares no ray convention"):
        dataclasses.replace(spec, ray_heading_index=None).ray_angles(np.zeros(13))


def test_dynamics_are_typed_and_match_the_robot_type() -> None:
    from pgbaselines.envs.task_spec import CarLimits, QuadrotorParams

    car, quad = task_spec_of("pgbaselines/CarNav-v1"), task_spec_of("pgbaselines/QuadTrap-v1")
    assert isinstance(car.dynamics, CarLimits) and isinstance(quad.dynamics, QuadrotorParams)
    assert not car.extra and not quad.extra  # nothing left in the bag of named constants
    with pytest.raises(ValueError, match="dynamics of a car must be CarLimits, got QuadrotorParams"):
        dataclasses.replace(car, dynamics=quad.dynamics)
    with pytest.raises(ValueError, match="speed_min < speed_max"):
        CarLimits(speed_min=2.0, speed_max=1.0)


def test_oc_reads_typed_dynamics_or_the_named_constants_of_extra() -> None:
    """An env that declares no typed dynamics but names its constants in ``extra`` specialises
    the OC model the same way."""
    from pgbaselines.baselines.oc.models import MODELS
    from pgbaselines.baselines.oc.selection import specialise

    car = task_spec_of("pgbaselines/CarNav-v1")
    d = car.dynamics
    named = dataclasses.replace(car, dynamics=None, extra=(
        ("v_min", d.speed_min), ("v_max", d.speed_max), ("omega_max", d.turn_rate_max),
        ("accel_max", d.accel_max), ("alpha_max", d.turn_accel_max)))
    for name in ("dubins3d", "ext_dubins5d"):
        assert specialise(MODELS[name], named, {}) == specialise(MODELS[name], car, {})
