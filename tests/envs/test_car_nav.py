"""CarNav-v1: rewards and terminations at hand-placed states, lidar values, dynamics, TaskSpec."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs import make_env
from pgbaselines.envs.car_nav import CAR_NAV_ID, CarNavConfig, CarNavEnv

STOP = np.array([2 * 0.8 / 2.8 - 1.0, 0.0], dtype=np.float32)  # commanded v ≈ 0, ω = 0


def placed(state: dict[str, float], **config: float) -> gym.Env:
    env = make_env(CAR_NAV_ID, config or None)
    env.reset(seed=0, options={"state": state})
    return env


@pytest.mark.parametrize(
    ("state", "reward", "flag"),
    [
        ({"x": 3.5, "y": 3.5}, 1000.0, "is_success"),  # inside the goal disc
        ({"x": 0.0, "y": 0.0}, -400.0, "is_collision"),  # on the box at the origin
        ({"x": 4.8, "y": -3.0}, -400.0, "is_collision"),  # 0.2 m from the right wall
        ({"x": -1.0, "y": 4.85}, -400.0, "is_collision"),  # 0.15 m from the top wall
        ({"x": 0.6, "y": 0.0}, -400.0, "is_collision"),  # 0.25 m from the box face
    ],
)
def test_reward_and_termination_at_placed_states(state: dict[str, float], reward: float, flag: str) -> None:
    env = placed(state)
    _, r, terminated, truncated, info = env.step(STOP)
    assert (r, terminated, truncated) == (reward, True, False)
    assert info[flag] is True
    assert info["reward_goal"] + info["reward_collision"] + info["reward_trap"] + info["reward_timeout"] == r
    assert sum(info[k] for k in ("is_success", "is_collision", "is_trap", "is_timeout")) == 1


def test_free_state_next_to_a_wall_is_not_a_collision() -> None:
    _, r, terminated, _, info = placed({"x": 4.65, "y": -3.0}).step(STOP)
    assert (r, terminated, info["is_collision"]) == (0.0, False, False)


def test_corner_collision_is_exact_where_eight_rays_miss() -> None:
    """Centre 0.283 m from the box corner (0.35, 0.35): a collision, though every ray reads > 0.3 m
    (heading 22.5°: the rays straddle the corner's direction 225°)."""
    env = placed({"x": 0.55, "y": 0.55, "theta": math.pi / 8})
    obs = env.unwrapped.core.observe(env.unwrapped._state)[0]
    assert obs[5:].min() > 0.3
    _, r, terminated, _, info = env.step(STOP)
    assert (r, terminated, info["is_collision"]) == (-400.0, True, True)


def test_lidar_against_hand_computed_distances() -> None:
    env = make_env(CAR_NAV_ID)
    obs, _ = env.reset(seed=0, options={"state": {"x": -2.0, "y": 0.0, "theta": 0.0}})
    # ray k at θ + 45°·k: box (0,0) face at x = −0.35; top wall out of range; left wall 3 m away
    # diagonally 3·√2; the box (−2,−2) top face y = −1.65 straight below
    d = 3.0 * math.sqrt(2.0)
    assert obs[5:].tolist() == pytest.approx([1.65, 5.0, 5.0, d, 3.0, d, 1.65, 5.0])
    assert obs[:5].tolist() == [-2.0, 0.0, 0.0, 0.0, 0.0]


def test_acceleration_limits_and_unicycle_step() -> None:
    env = placed({"x": 0.0, "y": -3.0, "theta": 0.5})
    obs, *_ = env.step(np.array([1.0, 1.0], dtype=np.float32))  # command (2 m/s, 2 rad/s)
    v, w = 2.0 * 0.1, 4.0 * 0.1  # one step of the 2 m/s², 4 rad/s² limits
    assert obs[3:5].tolist() == pytest.approx([v, w])
    want = [v * math.cos(0.5) * 0.1, -3.0 + v * math.sin(0.5) * 0.1, 0.5 + w * 0.1]
    assert obs[:3].tolist() == pytest.approx(want, rel=1e-6)
    for _ in range(20):
        obs, *_ = env.step(np.array([1.0, 1.0], dtype=np.float32))
    assert obs[3:5].tolist() == pytest.approx([2.0, 2.0])  # commanded values reached and held
    assert -math.pi <= obs[2] < math.pi  # heading wrapped


def test_timeout_is_the_truncating_step_and_pays_the_penalty() -> None:
    env = placed({"x": 0.0, "y": -3.0}, max_episode_steps=5, timeout_penalty=0.0)
    for k in range(5):
        _, r, terminated, truncated, info = env.step(STOP)
        assert truncated == info["is_timeout"] == (k == 4)
    assert (r, terminated, info["reward_timeout"]) == (0.0, False, 0.0)
    # default config: the env's count agrees with the registered TimeLimit (300 steps)
    env = make_env(CAR_NAV_ID)
    env.reset(seed=1, options={"state": {"x": 0.0, "y": -3.0}})
    steps = 0
    while True:
        steps += 1
        _, r, terminated, truncated, info = env.step(STOP)
        if terminated or truncated:
            break
    # v1: the authors' −400 on the timeout step
    assert (steps, truncated, info["is_timeout"], r, info["reward_timeout"]) == (300, True, True, -400.0, -400.0)


def test_starts_are_free_and_in_the_documented_region() -> None:
    env = CarNavEnv()
    spec = env.task_spec
    starts = np.array([env.reset(seed=s)[0][:3] for s in range(300)])
    assert np.all(np.abs(starts[:, 0] + 0.222) <= 0.5) and np.all(np.abs(starts[:, 1] + 3.273) <= 0.5)
    assert np.all((starts[:, 2] >= 0.0) & (starts[:, 2] <= math.pi))
    assert np.all(spec.classify(starts[:, :2].astype(np.float64)) == 0)


def test_task_spec_describes_the_observation() -> None:
    env = CarNavEnv()
    spec = env.task_spec
    assert spec.robot_type == "car" and spec.position_names == ("x", "y")
    assert spec.state_names == ("x", "y", "theta", "v", "omega")
    assert [c.index for c in spec.state_components] == [0, 1, 2, 3, 4]
    assert spec.observation_size == env.observation_space.shape[0] == 13
    assert (spec.collision_margin, spec.collision_shape, spec.dt, spec.max_episode_steps) == (0.3, "round", 0.1, 300)
    assert len(spec.obstacles) == 6 and all(b.half_extents == (0.35, 0.35) for b in spec.obstacles)
    assert (spec.goal.center, spec.goal.radius) == ((3.5, 3.5), 1.0)
    assert (spec.goal_reward, spec.collision_reward, spec.timeout_reward) == (1000, -400, -400)
    assert (spec.dynamics.speed_min, spec.dynamics.speed_max, spec.dynamics.turn_rate_max) == (-0.8, 2.0, 2.0)


def test_config_errors_name_the_problem() -> None:
    with pytest.raises(ConfigError, match=r"unknown key 'goal_radus'; valid keys: .*goal_radius"):
        gym.make(CAR_NAV_ID, config={"goal_radus": 0.5})
    with pytest.raises(ConfigError, match="n_rays: expected an integer"):
        CarNavEnv({"n_rays": 2.5})
    with pytest.raises(ConfigError, match="timeout_penalty"):
        CarNavConfig(timeout_penalty=400.0)
    with pytest.raises(ConfigError, match="start region touches"):
        CarNavEnv({"start_center": (-2.0, -2.6)})
    assert gym.make(CAR_NAV_ID, config={"goal_radius": 0.5}).unwrapped.task_spec.goal.radius == 0.5
    with pytest.raises(ValueError, match="unknown state component"):
        CarNavEnv().reset(options={"state": {"z": 1.0}})


def test_v2_is_v1_with_the_calibrated_control_period():
    """CarNav-v2 changes v1's defaults in the calibrated field alone, names itself in its TaskSpec,
    and a v2 trajectory equals v1's with that field set (the same physics)."""
    from dataclasses import asdict

    from pgbaselines.envs import task_spec_of
    from pgbaselines.envs.car_nav import CAR_NAV_V2_ID, CarNavV2Config

    v1, v2 = asdict(CarNavConfig()), asdict(CarNavV2Config())
    assert {k for k in v1 if v1[k] != v2[k]} == {"dt"} and v2["dt"] == 0.05
    assert task_spec_of(CAR_NAV_V2_ID).env_id == CAR_NAV_V2_ID and task_spec_of(CAR_NAV_V2_ID).dt == 0.05
    assert task_spec_of(CAR_NAV_ID).env_id == CAR_NAV_ID and task_spec_of(CAR_NAV_ID).dt == 0.1
    envs = [make_env(CAR_NAV_V2_ID), make_env(CAR_NAV_ID, {"dt": 0.05})]
    obs = [e.reset(seed=3)[0] for e in envs]
    action = np.array([0.7, -0.3], dtype=np.float32)
    for _ in range(20):
        obs = [e.step(action)[0] for e in envs]
    np.testing.assert_array_equal(obs[0], obs[1])
