"""TaskSpecs for the OC tests: the envs' own, or hand-made ones with the tasks' numbers (CarNav-v1;
QuadTrap as in its v0: start (3.75, 2) ± 0.5 m, trap on the floor; see ``QuadTrapEnv``'s Version History)."""

from __future__ import annotations

import math

import pytest

from pgbaselines.envs.task_spec import Box, Disc, StartRegion, StateComponent, TaskSpec


def car_task(**changes: object) -> TaskSpec:
    names = [("x", "m"), ("y", "m"), ("theta", "rad"), ("v", "m/s"), ("omega", "rad/s")]
    comps = tuple(StateComponent(n, i, u) for i, (n, u) in enumerate(names))
    centres = ((0, 0), (3, -1), (2, 1), (-2, -2), (0, 4), (-3, 2))
    spec = dict(
        env_id="CarNavLike-v0",
        robot_type="car",
        state_components=comps,
        position_names=("x", "y"),
        map_bounds=((-5.0, 5.0), (-5.0, 5.0)),
        obstacles=tuple(Box((float(x), float(y)), (0.35, 0.35)) for x, y in centres),
        collision_margin=0.3,
        collision_shape="round",
        start=StartRegion((-0.222, -3.273), (0.5, 0.5), (("theta", 0.0, math.pi),)),
        goal=Disc((3.5, 3.5), 1.0),
        goal_reward=1000.0,
        collision_reward=-400.0,
        dt=0.1,
        observation_size=13,
    )
    spec.update(changes)
    return TaskSpec(**spec)  # type: ignore[arg-type]


def quad_task(**changes: object) -> TaskSpec:
    names = [("x", "m"), ("v_x", "m/s"), ("z", "m"), ("v_z", "m/s"), ("psi", "rad"), ("omega", "rad/s")]
    comps = tuple(StateComponent(n, i, u) for i, (n, u) in enumerate(names))
    spec = dict(
        env_id="QuadTrapLike-v0",
        robot_type="quadrotor",
        state_components=comps,
        position_names=("x", "z"),
        map_bounds=((-5.0, 5.0), (0.0, 10.0)),
        obstacles=(
            Box((-2.0, 5.0), (0.75, 0.75)),
            Box((1.0, 8.5), (0.75, 0.5)),
            Box((3.75, 5.0), (1.5, 0.75)),
            Box((0.0, 1.0), (0.25, 1.0)),
        ),
        collision_margin=0.55,
        collision_shape="box",
        start=StartRegion((3.75, 2.0), (0.5, 0.5), (("v_x", 0, 0), ("v_z", 0, 0), ("psi", 0, 0), ("omega", 0, 0))),
        goal=Disc((4.0, 9.0), 1.0),
        goal_reward=1000.0,
        collision_reward=-400.0,
        trap=Box((2.5, 0.6), (0.75, 0.5)),
        trap_reward=100.0,
        dt=0.1,
        observation_size=14,
        extra=(("mass", 1.25), ("arm", 0.3), ("inertia_yy", 0.125), ("drag_v", 0.25),
               ("drag_psi", 0.02255), ("gravity", 9.81)),
    )
    spec.update(changes)
    return TaskSpec(**spec)  # type: ignore[arg-type]


def env_spec(env_id: str) -> TaskSpec | None:
    try:
        from pgbaselines.envs import task_spec_of
    except ImportError:
        return None
    return task_spec_of(env_id)


@pytest.fixture(scope="session")
def car() -> TaskSpec:
    """CarNav's own TaskSpec once the env exists, else the hand-made one."""
    return env_spec("pgbaselines/CarNav-v1") or car_task()


@pytest.fixture(scope="session")
def quad() -> TaskSpec:
    return env_spec("pgbaselines/QuadTrap-v1") or quad_task()
