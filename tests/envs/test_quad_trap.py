"""QuadTrap-v1: the paper's Euler step, the trap, the floor, rangefinder values, options, TaskSpec."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs import make_env
from pgbaselines.envs.quad_trap import QUAD_TRAP_ID, QuadTrapConfig, QuadTrapEnv

M, L, I_YY, CDV, CDPSI, G, DT = 1.25, 0.3, 0.125, 0.25, 0.02255, 9.81, 0.05
CUT = np.array([-1.0, -1.0], dtype=np.float32)  # both rotors at thrust_min
# The physics tests run on v0's geometry and thrust range (0–12 N, trap under the start), which
# put hover at action ≈ 0 and let the level robot drop; the v1 defaults have tests of their own.
V0 = {"thrust_min": 0.0, "thrust_max": 12.0, "trap_center": (3.75, 0.5), "trap_half_extents": (0.7, 0.5),
      "start_center": (3.75, 2.0), "start_half_extent": 0.5}


def placed(state: dict[str, float], **config: float) -> gym.Env:
    env = make_env(QUAD_TRAP_ID, {**V0, **config})
    env.reset(seed=0, options={"state": state})
    return env


def run(env: gym.Env, action: np.ndarray, limit: int = 1000) -> tuple[float, dict, int]:
    for k in range(1, limit + 1):
        _, r, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return r, info, k
    raise AssertionError("episode did not end")


def test_one_step_is_one_forward_euler_step_of_the_paper_model() -> None:
    s = np.array([-3.5, 0.4, 7.0, -0.2, 0.1, 0.3])  # x, v_x, z, v_z, ψ, ω
    a = np.array([0.3, -0.2], dtype=np.float32)
    f1, f2 = (float(a[0]) + 1.0) * 6.0, (float(a[1]) + 1.0) * 6.0  # [0, 12] N, linear
    _, vx, _, vz, psi, om = s
    xdot = np.array([
        vx,
        -CDV * vx / M + f1 / M * math.sin(psi) + f2 / M * math.sin(psi),
        vz,
        -(M * G + CDV * vz) / M + f1 / M * math.cos(psi) + f2 / M * math.cos(psi),
        om,
        -CDPSI * om / I_YY + L / I_YY * f1 - L / I_YY * f2,
    ])  # fmt: skip
    env = placed(dict(zip(("x", "v_x", "z", "v_z", "psi", "omega"), s, strict=True)))
    obs, r, terminated, _, _ = env.step(a)
    np.testing.assert_allclose(env.unwrapped.state, s + DT * xdot, rtol=1e-13, atol=1e-14)
    np.testing.assert_array_equal(obs[:6], (s + DT * xdot).astype(np.float32))
    assert (r, terminated) == (0.0, False)


def test_dropped_into_the_trap() -> None:
    env = placed({"x": 3.75, "z": 1.4})
    r, info, steps = run(env, CUT)
    assert (r, info["is_trap"], info["reward_trap"], info["is_collision"]) == (100.0, True, 100.0, False)
    assert 0.8 <= env.unwrapped.state[2] <= 1.0 and steps < 10  # caught at the trap's top face


def test_trap_is_checked_before_the_floor() -> None:
    _, r, terminated, _, info = placed({"x": 3.5, "z": 0.3}).step(CUT)
    assert (r, terminated, info["is_trap"]) == (100.0, True, True)


@pytest.mark.parametrize("x", [2.5, -2.0, -4.0])
def test_floor_outside_the_trap_is_a_collision(x: float) -> None:
    env = placed({"x": x, "z": 0.9})
    r, info, _ = run(env, CUT)
    assert (r, info["is_collision"], info["is_trap"]) == (-400.0, True, False)
    assert env.unwrapped.state[2] < 0.55  # the body (margin 0.55 m) reached the floor


@pytest.mark.parametrize(
    ("state", "reward", "flag"),
    [
        ({"x": 4.0, "z": 9.0}, 1000.0, "is_success"),
        ({"x": -2.0, "z": 9.6}, -400.0, "is_collision"),  # ceiling
        ({"x": 3.0, "z": 3.8}, -400.0, "is_collision"),  # under the big obstacle, inside its margin
        ({"x": 0.5, "z": 2.5}, -400.0, "is_collision"),  # above the pillar, inside its margin
        ({"x": -4.6, "z": 5.0}, -400.0, "is_collision"),  # left wall
    ],
)
def test_reward_at_placed_states(state: dict[str, float], reward: float, flag: str) -> None:
    hover = 2 * (0.5 * M * G) / 12.0 - 1.0
    _, r, terminated, _, info = placed(state).step(np.array([hover, hover], dtype=np.float32))
    assert (r, terminated, info[flag]) == (reward, True, True)


def test_v1_defaults_thrust_range_gravity_and_hover() -> None:
    """v1: thrust [5, 11] N per rotor (the appendix's MPC range): the level robot at minimum
    thrust (10 N < m g) falls, hover (action −0.62) holds until the timeout's −400."""
    cfg = QuadTrapConfig()
    assert (cfg.thrust_min, cfg.thrust_max, cfg.turnover_angle, cfg.start_pitch_spread) == (5.0, 11.0, 1.4, 0.1)
    env = make_env(QUAD_TRAP_ID, {"max_episode_steps": 40})
    env.reset(seed=0, options={"state": {"x": 1.2, "z": 2.0}})
    f1, f2 = env.unwrapped.core.thrusts(np.array([[-1.0, 1.0]]))
    assert (float(f1[0]), float(f2[0])) == (5.0, 11.0)
    z0 = env.unwrapped.state[2]
    for _ in range(5):
        env.step(CUT)
    assert env.unwrapped.state[3] < -0.3 and env.unwrapped.state[2] < z0  # falling
    hover = (0.5 * M * G - 8.0) / 3.0  # action of m g / 2 per rotor on [5, 11] N
    env.reset(seed=0, options={"state": {"x": 1.2, "z": 2.0}})
    r, info, steps = run(env, np.array([hover, hover], dtype=np.float32))
    assert (info["is_timeout"], steps, r) == (True, 40, 0.0)  # the authors' quadrotor timeout pays nothing


@pytest.mark.parametrize("start", [(1.2, 2.0), (0.9, 1.7), (1.5, 2.3), (0.9, 2.3), (1.5, 1.7)])
def test_v1_trap_is_reached_by_a_tilt_and_gravity_from_every_start_corner(start: tuple[float, float]) -> None:
    """Tilt right for 0.15 s, stop the rotation, cut the thrust: the robot sinks and drifts into
    the trap in about a second (the lure of paper §IV-B)."""
    env = make_env(QUAD_TRAP_ID)
    env.reset(seed=0, options={"state": {"x": start[0], "z": start[1]}})
    plan = [np.array([1.0, -1.0])] * 3 + [np.array([-1.0, 1.0])] * 3 + [CUT] * 60
    steps = 0
    for a in plan:
        _, r, terminated, truncated, info = env.step(a.astype(np.float32))
        steps += 1
        if terminated or truncated:
            break
    assert (r, info["is_trap"]) == (100.0, True) and steps <= 30


def test_turnover_is_a_crash_and_start_pitch_spreads() -> None:
    env = placed({"x": -3.0, "z": 7.0, "psi": 1.35, "omega": 3.0})
    _, r, terminated, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert (r, terminated, info["is_collision"]) == (-400.0, True, True)  # ψ = 1.35 + 0.05·3 > 1.4
    off = placed({"x": -3.0, "z": 7.0, "psi": 1.35, "omega": 3.0}, turnover_angle=None)
    assert off.step(np.zeros(2, dtype=np.float32))[1:3] == (0.0, False)
    pitches = np.array([QuadTrapEnv().reset(seed=s)[0][4] for s in range(200)])
    assert np.all(np.abs(pitches) <= 0.1 + 1e-6) and pitches.std() > 0.04  # uniform ± 0.1 rad


def test_rangefinder_against_hand_computed_distances() -> None:
    env = make_env(QUAD_TRAP_ID, V0)
    obs, _ = env.reset(options={"state": {"x": 3.75, "z": 1.9}})
    d1, d5 = 1.25 * math.sqrt(2.0), 1.9 * math.sqrt(2.0)
    # +x wall, diagonal to the wall, big obstacle above, nothing in range, pillar, floor diagonally,
    # floor below, diagonal to the wall
    level = [1.25, d1, 2.35, 5.0, 3.5, d5, 1.9, d1]
    assert obs[6:].tolist() == pytest.approx(level, abs=1e-6)
    obs, _ = env.reset(options={"state": {"x": 3.75, "z": 1.9, "psi": math.pi / 2}})
    assert obs[6:].tolist() == pytest.approx(np.roll(level, 2).tolist(), abs=1e-6)  # body-fixed rays


def test_motor_lag_and_noise_options() -> None:
    tau = 0.1
    env = placed({"x": -3.0, "z": 7.0}, motor_time_constant=tau)
    env.step(np.array([1.0, 1.0], dtype=np.float32))
    hover = 0.5 * M * G
    f = hover + (1.0 - math.exp(-DT / tau)) * (12.0 - hover)
    assert env.unwrapped.state[3] == pytest.approx(DT * (2 * f - M * G) / M)
    noisy = [placed({"x": -3.0, "z": 7.0}, accel_noise_std=1.0) for _ in range(2)]
    a = np.zeros(2, dtype=np.float32)
    outs = [[e.step(a)[0] for _ in range(3)] for e in noisy]
    np.testing.assert_array_equal(outs[0], outs[1])  # the noise comes from the seeded np_random
    quiet = placed({"x": -3.0, "z": 7.0})
    assert not np.array_equal([quiet.step(a)[0] for _ in range(3)], outs[0])


def test_task_spec_describes_the_observation() -> None:
    env = QuadTrapEnv(V0)
    spec = env.task_spec
    assert spec.robot_type == "quadrotor" and spec.position_names == ("x", "z")
    assert spec.state_names == ("x", "v_x", "z", "v_z", "psi", "omega")
    assert spec.position_indices == (0, 2) and spec.observation_size == env.observation_space.shape[0] == 14
    assert (spec.collision_margin, spec.collision_shape, spec.trap_reward) == (0.55, "box", 100.0)
    assert spec.trap is not None and spec.trap.lower == (3.05, 0.0) and spec.trap.upper == pytest.approx((4.45, 1.0))
    d = spec.dynamics
    assert (d.mass, d.arm, d.inertia_yy, d.drag_v, d.drag_psi, d.gravity) == (M, L, I_YY, CDV, CDPSI, G)
    assert (d.thrust_min, d.thrust_max) == (0.0, 12.0)
    assert spec.dt == DT and spec.max_episode_steps == 400


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="start region overlaps the trap"):
        QuadTrapConfig(**{**V0, "start_center": (3.75, 1.2)})
    with pytest.raises(ConfigError, match="climb"):
        QuadTrapConfig(thrust_min=0.0, thrust_max=5.0)
    with pytest.raises(ConfigError, match="thrust_min < thrust_max"):
        QuadTrapConfig(thrust_min=9.0, thrust_max=8.0)
    with pytest.raises(ConfigError, match="turnover_angle"):
        QuadTrapConfig(turnover_angle=0.0)
    QuadTrapConfig(thrust_min=7.0, thrust_max=10.0)  # the authors' env range is allowed
    with pytest.raises(ConfigError, match=r"unknown key 'motor_lag'; valid keys: .*motor_time_constant"):
        make_env(QUAD_TRAP_ID, {"motor_lag": 0.1})
    with pytest.raises(ValueError, match="outside the observation bounds"):
        QuadTrapEnv().reset(options={"state": {"x": 3.0, "v_x": 1e4}})
