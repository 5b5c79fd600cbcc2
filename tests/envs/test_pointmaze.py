"""PointMaze through its adapter (envs/pointmaze.py): the installed gymnasium-robotics env, its
options, the flattened observation, the TaskSpec read from the maze and the MuJoCo model, the
outcome flags, and the damped double integrator identified from the env's own steps."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

from pgbaselines.baselines.oc.selection import select_model
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs import env_config_class, make_env, make_vec, task_spec_of
from pgbaselines.envs.outcomes import ended_as, outcome_rates, wall_contact_rates
from pgbaselines.envs.pointmaze import PointMazeConfig, env_kwargs
from pgbaselines.envs.task_spec import OUTCOME_COLLISION, OUTCOME_GOAL, OUTCOME_NONE, Box

UMAZE, MEDIUM = "PointMaze_UMaze-v3", "PointMaze_Medium-v3"
BALL_MASS = 4.0 / 3.0 * math.pi * 0.1**3 * 1000.0  # [kg] point.xml: sphere r = 0.1 m, density 1000
H = 0.01  # [s] point.xml timestep, frame_skip 1


def test_the_taskspec_is_read_from_the_installed_maze_and_model() -> None:
    spec = task_spec_of(UMAZE)
    # U_MAZE's interior walls (row 2, columns 1 and 2) at x = j − 2, y = 2 − i [m]
    assert spec.obstacles == (Box((-1.0, 0.0), (0.5, 0.5)), Box((0.0, 0.0), (0.5, 0.5)))
    assert spec.map_bounds == ((-1.5, 1.5), (-1.5, 1.5))  # the border walls' inner faces
    assert spec.collision_margin == pytest.approx(0.1) and spec.collision_shape == "round"
    assert spec.start.center == (-1.0, -1.0) and spec.start.half_extents == (0.25, 0.25)  # cell (3, 1)
    assert spec.goal.center == (-1.0, 1.0) and spec.goal.radius == 0.45  # cell (1, 1)
    assert (spec.goal_reward, spec.collision_reward, spec.timeout_reward) == (1.0, 0.0, 0.0)
    d = spec.dynamics
    assert d.mass == pytest.approx(BALL_MASS, rel=1e-9) and (d.damping, d.gear, d.speed_max) == (1.0, 100.0, 5.0)
    assert (d.physics_dt, d.frame_skip, spec.dt, spec.max_episode_steps) == (H, 1, H, 300)
    medium = task_spec_of(MEDIUM)
    assert len(medium.obstacles) == 10 and medium.map_bounds == ((-3.0, 3.0), (-3.0, 3.0))
    assert medium.max_episode_steps == 600 and medium.goal.center == (2.5, -2.5)
    assert spec.classify(np.array([[-1.0, 1.0], [0.0, 0.55], [1.0, 1.0], [1.45, -1.0]])).tolist() == [
        OUTCOME_GOAL, OUTCOME_COLLISION, OUTCOME_NONE, OUTCOME_COLLISION]


def test_the_flat_observation_is_gymnasiums_flatten_in_the_dict_key_order() -> None:
    import gymnasium as gym

    cfg = PointMazeConfig()
    raw = gym.make(UMAZE, **env_kwargs(cfg))
    env = make_env(UMAZE)
    obs, _ = env.reset(seed=3)
    d, _ = raw.reset(seed=3)
    spec = task_spec_of(env)
    assert spec.observation_size == obs.shape[0] == 8 and obs.dtype == env.observation_space.dtype == np.float32
    flat = np.concatenate([d["achieved_goal"], d["desired_goal"], d["observation"]]).astype(np.float32)
    np.testing.assert_array_equal(obs, flat)
    np.testing.assert_array_equal(obs[[c.index for c in spec.state_components]], d["observation"].astype(np.float32))
    for _ in range(5):
        a = np.array([0.3, -0.2], dtype=np.float32)
        obs, *_ = env.step(a)
        d, *_ = raw.step(a)
    np.testing.assert_array_equal(obs[4:], d["observation"].astype(np.float32))


def test_the_options_are_the_env_arguments_and_bad_ones_are_config_errors() -> None:
    kwargs = env_kwargs(PointMazeConfig())
    assert kwargs["continuing_task"] is False
    assert kwargs["maze_map"][3][1] == "r" and kwargs["maze_map"][1][1] == "g"
    assert sum(c in ("r", "g") for row in kwargs["maze_map"] for c in row) == 2
    assert env_config_class(MEDIUM)().max_episode_steps == 600
    for given, match in [({"goal_cell": (2, 1)}, "not a free cell"), ({"reset_cell": (9, 9)}, "not a free cell"),
                         ({"goal_cell": (3, 1)}, "must differ"), ({"continuing": False}, "continuing"),
                         ({"max_episode_steps": 0}, "max_episode_steps")]:
        with pytest.raises(ConfigError, match=match):
            make_env(UMAZE, given)


def test_starts_and_goals_come_from_the_configured_cells() -> None:
    env = make_env(UMAZE, {"reset_cell": (1, 3), "goal_cell": (3, 3)})
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        assert np.all(np.abs(obs[4:6] - (1.0, 1.0)) <= 0.25) and np.all(np.abs(obs[2:4] - (1.0, -1.0)) <= 0.25)
        assert np.all(obs[6:] == 0.0)


def _drive_to_goal(env, obs: np.ndarray, steps: int) -> tuple[bool, bool, dict]:
    """A PD controller on the desired goal (same corridor: no wall in between)."""
    for _ in range(steps):
        u = np.clip(2.0 * (obs[2:4] - obs[4:6]) - 0.5 * obs[6:8], -1.0, 1.0).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(u)
        if terminated or truncated:
            return terminated, truncated, info
    return False, False, info


def test_outcomes_success_from_the_env_timeout_and_walls_are_no_crash() -> None:
    env = make_env(UMAZE, {"reset_cell": (1, 3), "goal_cell": (1, 1)})  # both in the top corridor
    obs, _ = env.reset(seed=0)
    terminated, truncated, info = _drive_to_goal(env, obs, 300)
    assert terminated and not truncated and info["success"] and ended_as(info)["success"]
    assert not info["is_timeout"] and not info["is_collision"] and info["reward_goal"] == 1.0
    obs, _ = env.reset(seed=1)
    contacts, infos = 0, []
    for _ in range(300):  # push right into the wall: contact, but the episode goes on to the time limit
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        contacts += info["wall_contact"]
        assert not terminated and reward == 0.0
    assert truncated and info["is_timeout"] and not info["is_success"] and not info["is_collision"]
    assert contacts == info["wall_contact_steps"] > 200
    infos.append(info)
    assert wall_contact_rates(infos) == {"wall_contact": 1.0, "wall_contact_steps": float(contacts)}
    assert outcome_rates(infos)["collision"] == 0.0 and outcome_rates(infos)["timeout"] == 1.0


def test_the_vectorised_env_reports_the_outcomes_and_seeds_like_the_single_one() -> None:
    venv = make_vec(UMAZE, 2, seed=5)
    obs = venv.reset()
    single, _ = make_env(UMAZE).reset(seed=6)
    np.testing.assert_array_equal(obs[1], single)
    for _ in range(300):
        obs, _, dones, infos = venv.step(np.zeros((2, 2), dtype=np.float32))
    assert dones.all() and all(ended_as(i)["timeout"] and "episode" in i for i in infos)


def test_the_oc_model_is_the_damped_double_integrator_identified_from_the_env_steps() -> None:
    """Least squares on MuJoCo's steps away from walls and the speed clip: per axis
    v' = a·v + b·u. MuJoCo's Euler integrator treats joint damping implicitly, so
    a = m / (m + h·c), b = h·gear / (m + h·c): with the source's gear = 100, m = h·gear·a/b and
    c = m·(1 − a)/(a·h) must be the sphere's 4.189 kg and the joints' damping 1."""
    env = make_env(UMAZE, {"reset_cell": (1, 2), "goal_cell": (3, 1)})
    rng = np.random.default_rng(0)
    v0, u, v1, dp = [], [], [], []
    for episode in range(3):
        obs, _ = env.reset(seed=episode)
        for _ in range(100):
            a = rng.uniform(-0.3, 0.3, 2).astype(np.float32)
            nxt, _, terminated, truncated, info = env.step(a)
            if not info["wall_contact"] and np.all(np.abs(obs[6:]) < 5.0):
                v0.append(obs[6:]), u.append(a.astype(np.float64)), v1.append(nxt[6:])
                dp.append(nxt[4:6] - obs[4:6])
            obs = nxt
            if terminated or truncated:
                break
    v0, u, v1, dp = (np.array(z, dtype=np.float64) for z in (v0, u, v1, dp))  # float32 observations
    assert len(v0) > 200
    fits = [np.linalg.lstsq(np.stack([v0[:, k], u[:, k]], axis=1), v1[:, k], rcond=None)[0] for k in (0, 1)]
    (a, b), (a_y, b_y) = fits
    assert (a, b) == pytest.approx((a_y, b_y), rel=1e-5)  # the two axes are one system
    mass = H * 100.0 * a / b
    damping = mass * (1.0 - a) / (a * H)
    # float32 observations limit the fit to ≈ 1e-7 in a (1 − a = 0.0024): 1e-3 on the damping
    assert mass == pytest.approx(BALL_MASS, rel=1e-5) and damping == pytest.approx(1.0, rel=1e-3)
    np.testing.assert_allclose(dp, H * v1, atol=1e-6)  # semi-implicit: the new velocity moves the ball
    # the OC model (constants from the TaskSpec) over one env step: ZOH of m v̇ = gear·u − c·v
    model = select_model(task_spec_of(UMAZE)).model
    assert model.name == "point_mass4d"
    x = np.array([0.0, 0.0, 1.0, 0.0])
    a_model = model.step(x, np.zeros(2), H)[2]
    b_model = model.step(np.zeros(4), np.array([1.0, 0.0]), H)[2]
    assert a_model == pytest.approx(a, abs=1e-5) and b_model == pytest.approx(b, rel=2e-3)
    assert a_model == pytest.approx(math.exp(-H / BALL_MASS), rel=1e-9)


def test_list_shows_the_taskspec_and_the_oc_model_and_show_env_draws_the_maze(tmp_path) -> None:
    import json

    from typer.testing import CliRunner

    from pgbaselines.cli import app

    runner = CliRunner()
    result = runner.invoke(app, ["list", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output[result.output.index("{"):])
    notes = data["env_notes"][UMAZE]
    assert notes["OC model (paper §III-B selection)"].startswith("point_mass4d")
    assert notes["TaskSpec (RL info)"].startswith("point_mass; state x@4, y@5, v_x@6, v_y@7 of 8")
    assert "2 obstacles, margin 0.1 m" in notes["TaskSpec (RL info)"]
    assert {f["name"] for f in data["env_config"][MEDIUM]} == {"reset_cell", "goal_cell", "continuing_task",
                                                               "max_episode_steps"}
    assert all(f["doc"] for f in data["env_config"][MEDIUM])
    out = tmp_path / "umaze.png"
    result = runner.invoke(app, ["show-env", UMAZE, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_random_policy_probe_counts_goals_timeouts_and_wall_contacts() -> None:
    from pgbaselines.run.config import load_experiment
    from pgbaselines.run.probe import CONTACTS, OUTCOMES, probe_trial, random_policy_outcomes

    trial = probe_trial(load_experiment("pointmaze", [], None, None, None), UMAZE)
    rates = random_policy_outcomes(trial, 4)
    assert set(rates) == {*OUTCOMES, "other", "return", "length", "episodes", *CONTACTS}
    assert rates["goal"] + rates["timeout"] == 1.0 and rates["collision"] == rates["trap"] == rates["other"] == 0.0
    assert rates["return"] == rates["goal"]  # sparse reward 1 at the goal, the episode's only reward
    # every episode that touched a wall did so on ≥ 1 step, and on no more steps than it had
    assert rates["wall_contact"] <= rates["wall_contact_steps"] <= 300.0 * rates["wall_contact"]
    assert rates["length"] <= 300.0
    assert rates == random_policy_outcomes(trial, 4)  # seeded: the same episodes again


def test_the_pointmaze_experiment_records_the_env_options() -> None:
    from pgbaselines.run.config import load_experiment

    exp = load_experiment("pointmaze", [], None, None, None)
    assert exp.envs == (UMAZE, MEDIUM) and exp.baselines == ("vpi", "oc", "stein", "qprop") and len(exp.seeds) >= 30
    assert exp.engine == "vectorized"
    trials = {t.env_id: t for t in exp.trials()}
    assert trials[UMAZE].to_dict()["env_config"] == {"reset_cell": [3, 1], "goal_cell": [1, 1],
                                                      "continuing_task": False, "max_episode_steps": 300}
    assert trials[MEDIUM].env_config.goal_cell == (6, 6)


def test_building_pointmaze_in_a_fresh_process_prints_nothing():
    """gymnasium-robotics' import notice about the Adroit envs (farama-notifications) is not the
    suite's output: a fresh process that builds a maze writes nothing to stderr."""
    import subprocess
    import sys

    code = "from pgbaselines.envs import make_env; make_env('PointMaze_UMaze-v3').close()"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
