"""HighwayNav-v1: highway-env's car in the yard (envs/highway_nav.py). Fast: a few seconds."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import pgbaselines.envs as envs
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs.base import INFO_KEYS
from pgbaselines.envs.highway_nav import HighwayNavEnv
from pgbaselines.envs.highway_scene import HALF_DIAGONAL, HALF_WIDTH, HIGHWAY_NAV_ID, HighwayNavConfig
from pgbaselines.envs.task_spec import OUTCOME_COLLISION, OUTCOME_GOAL, OUTCOME_NONE

LOWER_ROUTE = ((-8.0, -11.5), (2.0, -11.5), (8.0, -4.0), (22.0, 0.0))  # [m] waypoints below the block
UPPER_ROUTE = ((-8.0, 5.0), (0.0, 12.5), (6.0, 12.0), (22.0, 0.0))  # [m] above it


def drive(env: HighwayNavEnv, waypoints: tuple[tuple[float, float], ...], seed: int,
          speed: float = 4.0) -> tuple[dict, int]:
    """A scripted driver: steer at the next waypoint (proportional), hold ``speed`` [m/s]."""
    env.reset(seed=seed)
    todo = list(waypoints)
    while True:
        x, y, theta, v = env.state
        while len(todo) > 1 and math.dist((x, y), todo[0]) < 3.0:
            todo.pop(0)
        err = (math.atan2(todo[0][1] - y, todo[0][0] - x) - theta + math.pi) % (2 * math.pi) - math.pi
        action = np.array([np.clip(0.6 * (speed - v), -1, 1), np.clip(2.0 * err / (math.pi / 4), -1, 1)],
                          dtype=np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return info | {"reward": reward}, env.elapsed_steps


def outcome_at(env: HighwayNavEnv, x: float, y: float, theta: float) -> int:
    """highway-env's verdict on a car parked at (x, y, θ): one step at rest with zero action."""
    env.reset(options={"state": {"x": x, "y": y, "theta": theta, "v": 0.0}})
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    return OUTCOME_GOAL if info["is_success"] else OUTCOME_COLLISION if info["is_collision"] else OUTCOME_NONE


def test_registered_and_checkers_pass_without_warnings() -> None:
    assert HIGHWAY_NAV_ID in envs.ENV_IDS
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(HIGHWAY_NAV_ID, render_mode="rgb_array")
        assert env.spec is not None and env.spec.max_episode_steps == HighwayNavConfig().max_episode_steps
        gym_check_env(env.unwrapped)
        sb3_check_env(HighwayNavEnv(), warn=True)
    assert not [str(w.message) for w in caught]
    img = env.unwrapped.render()
    assert img.dtype == np.uint8 and img.ndim == 3


def test_seeded_runs_are_identical_and_obs_in_bounds() -> None:
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (120, 2)).astype(np.float32)
    runs = []
    for _ in range(2):
        env = HighwayNavEnv()
        obs, _ = env.reset(seed=7)
        trace = [obs]
        for a in actions:
            obs, reward, terminated, truncated, info = env.step(a)
            assert env.observation_space.contains(obs)
            assert set(info) == set(INFO_KEYS) and info["is_trap"] is False
            trace.append(np.append(obs, reward))
            if terminated or truncated:
                obs, _ = env.reset()
                trace.append(obs)
        runs.append(np.concatenate(trace))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_start_distribution_matches_task_spec() -> None:
    env = HighwayNavEnv()
    start = env.task_spec.start
    others = {n: (lo, hi) for n, lo, hi in start.others}
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        assert np.all(np.abs(obs[:2] - start.center) <= np.asarray(start.half_extents) + 1e-5)
        assert others["theta"][0] - 1e-6 <= obs[2] <= others["theta"][1] + 1e-6
        assert obs[3] == 0.0 and not env.vehicle.crashed


def test_hand_built_collision_goal_and_wall() -> None:
    env = HighwayNavEnv()
    # on the central block
    assert outcome_at(env, 0.0, 3.0, 0.7) == OUTCOME_COLLISION
    env.reset(options={"state": [0.0, 3.0, 0.7, 0.0]})
    _, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert terminated and not truncated and reward == -400.0
    assert info["is_collision"] and not info["is_success"] and info["reward_collision"] == -400.0
    # on the goal pad
    env.reset(options={"state": {"x": 22.0, "y": 0.5}})
    _, reward, terminated, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert terminated and reward == 1000.0 and info["is_success"] and info["reward_goal"] == 1000.0
    # full speed at the right wall: highway-env crashes it before the centre reaches the wall
    env.reset(options={"state": {"x": 24.0, "y": 12.0, "theta": 0.0, "v": 6.0}})
    for _ in range(10):
        obs, reward, terminated, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        if terminated:
            break
    assert info["is_collision"] and reward == -400.0 and obs[0] < 30.0 - HALF_WIDTH


def test_task_spec_agrees_with_highway_env_away_from_boundaries() -> None:
    """Certain for any heading: centre within the car's half width of a box/wall (collision) or
    of the pad (goal); beyond its half diagonal from all of them (neither). TaskSpec.classify
    must give the same answer there; in between highway-env depends on the heading."""
    env = HighwayNavEnv()
    spec = env.task_spec
    pad = env.config.goal_half_size
    (x_lo, x_hi), (y_lo, y_hi) = spec.map_bounds
    rng = np.random.default_rng(3)
    pts = rng.uniform((x_lo - 0.9, y_lo - 0.9), (x_hi + 0.9, y_hi + 0.9), (4000, 2))
    wall = np.min(np.stack([pts[:, 0] - x_lo, x_hi - pts[:, 0], pts[:, 1] - y_lo, y_hi - pts[:, 1]]), axis=0)
    box = np.min(np.stack([b.distance(pts) for b in spec.obstacles]), axis=0)
    obstacle = np.where(wall < 0, 0.0, np.minimum(wall, box))  # [m] centre to the nearest box or wall
    to_pad = np.linalg.norm(np.maximum(np.abs(pts - spec.goal.center) - pad, 0.0), axis=-1)
    sure_goal = to_pad < HALF_WIDTH - 0.05
    sure_hit = (obstacle < HALF_WIDTH - 0.05) & ~sure_goal
    sure_free = (obstacle > HALF_DIAGONAL + 0.05) & (to_pad > HALF_DIAGONAL + 0.05)
    counts = {"goal": 0, "collision": 0, "none": 0}
    for (x, y), g, h, f in zip(pts, sure_goal, sure_hit, sure_free, strict=True):
        if not (g or h or f) or (counts["none"] > 300 and f) or (counts["collision"] > 300 and h):
            continue
        got = outcome_at(env, float(x), float(y), float(rng.uniform(-math.pi, math.pi)))
        want = OUTCOME_GOAL if g else OUTCOME_COLLISION if h else OUTCOME_NONE
        assert got == want, (x, y, got, want)
        assert spec.classify(np.array([x, y])) == want, (x, y)
        counts[("goal", "collision", "none")[[g, h, f].index(True)]] += 1
    assert min(counts.values()) >= 10, counts


def test_broad_phase_changes_nothing() -> None:
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (300, 2)).astype(np.float32)
    actions[:, 0] = np.clip(0.4 * actions[:, 0] + 0.3, -1, 1)  # longer episodes that reach walls
    traces = []
    for broad in (True, False):
        env = HighwayNavEnv({"broad_phase": broad})
        env.reset(seed=11)
        trace = []
        for a in actions:
            obs, reward, terminated, truncated, _ = env.step(a)
            trace.append(np.append(obs, reward))
            if terminated or truncated:
                env.reset()
        traces.append(np.array(trace))
    np.testing.assert_array_equal(traces[0], traces[1])
    assert np.any(traces[0][:, -1] != 0.0)


@pytest.mark.parametrize("route", [LOWER_ROUTE, UPPER_ROUTE], ids=["below", "above"])
def test_scripted_driver_reaches_the_goal(route: tuple[tuple[float, float], ...]) -> None:
    env = HighwayNavEnv()
    for seed in range(3):
        info, steps = drive(env, route, seed)
        assert info["is_success"] and info["reward"] == 1000.0, (seed, info)
        assert steps < env.config.max_episode_steps // 2


def test_time_limit_truncates_with_timeout_info() -> None:
    env = envs.make_env(HIGHWAY_NAV_ID, {"max_episode_steps": 5, "timeout_penalty": -400.0})
    env.reset(seed=0)
    for k in range(5):
        _, reward, terminated, truncated, info = env.step(np.array([-1.0, 0.0], dtype=np.float32))  # brake
        assert not terminated and truncated == (k == 4) and info["is_timeout"] == (k == 4)
    assert reward == -400.0 and info["reward_timeout"] == -400.0


def test_config_errors_are_one_line() -> None:
    with pytest.raises(ConfigError, match="valid keys"):
        HighwayNavEnv({"no_such_key": 1})
    with pytest.raises(ConfigError, match="start region"):
        HighwayNavEnv({"start_center": (-12.0, 8.0)})
    with pytest.raises(ConfigError, match="collision_margin"):
        HighwayNavEnv({"collision_margin": 0.5})
    with pytest.raises(ConfigError, match="simulation_frequency"):
        HighwayNavEnv({"simulation_frequency": 7})


def test_make_vec_is_dummy_of_monitors_and_task_spec_flows() -> None:
    venv = envs.make_vec(HIGHWAY_NAV_ID, 2, seed=3)
    assert isinstance(venv, DummyVecEnv) and all(isinstance(e, Monitor) for e in venv.envs)
    obs = venv.reset()
    assert obs.shape == (2, 12)
    assert envs.task_spec_of(venv) == envs.task_spec_of(HIGHWAY_NAV_ID) == HighwayNavEnv().task_spec
    venv.close()


def test_oc_selection_picks_the_kinematic_car() -> None:
    from pgbaselines.baselines.oc.selection import select_model

    spec = HighwayNavEnv().task_spec
    choice = select_model(spec)
    # the Dubins car passes the paper's two criteria but cannot turn around in the yard (criterion 3)
    assert choice.model.name == "kinematic_car3d" and choice.obs_indices == (0, 1, 2)
    failing = {c.model: c.criterion1_missing for c in choice.checks if not c.passes}
    assert failing == {"dubins3d": (), "ext_dubins5d": ("omega",), "bicycle4d": ("delta",)}


def test_perf_rows_and_env_map(tmp_path) -> None:
    from pgbaselines.envs.maps import save_env_map
    from pgbaselines.tools.perf_envs import format_perf_table
    from pgbaselines.tools.perf_highway import highway_perf_rows

    rows = highway_perf_rows(seconds_per_row=0.01)
    assert [(r["env"], r["mode"], r["n_envs"]) for r in rows] == [
        (HIGHWAY_NAV_ID, "single", 1), (HIGHWAY_NAV_ID, "subproc", 2), (HIGHWAY_NAV_ID, "dummy", 64),
        ("parking-v0", "single", 1)]
    assert all(r["steps_per_s"] > 0 for r in rows) and rows[2]["speedup_vs_dummy64"] == 1.0
    assert "subproc" in format_perf_table(rows)
    out = save_env_map(HIGHWAY_NAV_ID, tmp_path / "highway.png", seed=3)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000


def test_importing_the_envs_does_not_import_highway_env() -> None:
    import subprocess
    import sys

    code = "import sys, pgbaselines.envs; assert 'highway_env' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_packaged_highway_experiment_and_its_oc_problem() -> None:
    from pgbaselines.baselines import make_baseline
    from pgbaselines.baselines.oc.pipeline import problem_and_key
    from pgbaselines.run.config import load_experiment

    exp = load_experiment("highway")
    assert exp.envs == (HIGHWAY_NAV_ID,) and set(exp.baselines) == {"vpi", "oc", "stein", "qprop"}
    trials = exp.trials()
    for t in trials:
        make_baseline(t.baseline_class, t.baseline_config)  # every baseline config validates
    oc = next(t for t in trials if t.baseline == "oc")
    cfg = oc.baseline_config.value_config()
    choice, problem, _ = problem_and_key(envs.task_spec_of(HIGHWAY_NAV_ID), cfg)
    spec = envs.task_spec_of(HIGHWAY_NAV_ID)
    # the speed-and-curvature car: reverse to full speed, full steering at any speed
    assert choice.model.name == "kinematic_car3d"
    assert problem.control_bounds[0] == (spec.dynamics.speed_min, spec.dynamics.speed_max)
    assert problem.control_bounds[1][1] == pytest.approx(spec.dynamics.turn_rate_per_speed)
