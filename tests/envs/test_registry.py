"""The public entry points (make_vec, task_spec_of, …), env checkers, determinism, and the
TaskSpec against an independent reading of the envs' docstrings (Rewards) and against the env's own reward."""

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
from pgbaselines.envs import ENV_IDS, make_env, make_vec, task_spec_of
from pgbaselines.envs.car_nav import CAR_NAV_ID
from pgbaselines.envs.quad_trap import QUAD_TRAP_ID

OURS = (CAR_NAV_ID, QUAD_TRAP_ID)
CAR_BOXES = ((0, 0), (3, -1), (2, 1), (-2, -2), (0, 4), (-3, 2))
QUAD_BOXES = ((-2, 5, 0.75, 0.75), (1, 8.5, 0.75, 0.5), (3.75, 5, 1.5, 0.75), (0, 1, 0.25, 1.0))


def car_reward(x: float, y: float) -> float:
    """CarNav-v1's reward rule read independently: goal disc, then 0.3 m from a wall or a 0.7 m box."""
    if math.hypot(x - 3.5, y - 3.5) <= 1.0:
        return 1000.0
    if not (-4.7 <= x <= 4.7 and -4.7 <= y <= 4.7):
        return -400.0
    for cx, cy in CAR_BOXES:
        if math.hypot(max(abs(x - cx) - 0.35, 0.0), max(abs(y - cy) - 0.35, 0.0)) < 0.3:
            return -400.0
    return 0.0


def quad_reward(x: float, z: float) -> float:
    if math.hypot(x - 4.0, z - 9.0) <= 1.0:
        return 1000.0
    if 2.25 <= x <= 4.45 and 0.25 <= z <= 3.25:  # v1: under the big obstacle, right of the start
        return 100.0
    if not (-4.45 <= x <= 4.45 and 0.55 <= z <= 9.45):
        return -400.0
    for cx, cz, hw, hh in QUAD_BOXES:
        if abs(x - cx) <= hw + 0.55 and abs(z - cz) <= hh + 0.55:
            return -400.0
    return 0.0


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_and_sb3_checkers_pass_without_warnings(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # gymnasium's own note on an id with a newer version (CarNav-v1 beside v2) is not a check
        warnings.filterwarnings("ignore", message=".*is out of date. You should consider upgrading",
                                category=DeprecationWarning)
        gym_check_env(gym.make(env_id).unwrapped)
        sb3_check_env(gym.make(env_id).unwrapped, warn=True)


@pytest.mark.parametrize(("env_id", "config"), [
    (CAR_NAV_ID, None), (QUAD_TRAP_ID, None), (QUAD_TRAP_ID, {"accel_noise_std": 1.0, "motor_time_constant": 0.05}),
])
def test_same_seed_same_trajectory(env_id: str, config: dict | None) -> None:
    runs = []
    for _ in range(2):
        env = make_env(env_id, config)
        rng = np.random.default_rng(3)
        trace = [env.reset(seed=42)[0]]
        for _ in range(200):
            obs, r, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            trace.append(np.append(obs, r))
            if terminated or truncated:
                trace.append(env.reset()[0])
        runs.append(np.concatenate(trace))
    assert np.array_equal(runs[0], runs[1])


@pytest.mark.parametrize(("env_id", "reference", "box"), [
    (CAR_NAV_ID, car_reward, ((-5.5, 5.5), (-5.5, 5.5))),
    (QUAD_TRAP_ID, quad_reward, ((-5.5, 5.5), (-0.5, 10.5))),
])
def test_task_spec_matches_design_and_the_env_reward(env_id: str, reference, box) -> None:
    spec = task_spec_of(env_id)
    rng = np.random.default_rng(0)
    pts = rng.uniform((box[0][0], box[1][0]), (box[0][1], box[1][1]), (20000, 2))
    want = np.array([reference(x, y) for x, y in pts])
    assert np.array_equal(spec.reward(pts), want)
    assert {0.0, 1000.0, -400.0} <= set(want.tolist())
    # the env's reward on random placed states is the TaskSpec's reward of the new position, and
    # every lidar reading below the margin means a collision (the rays see only part of it)
    env = make_env(env_id)
    i, j = spec.position_indices
    seen = set()
    for k in range(300):
        x, y = rng.uniform((box[0][0] + 0.4, box[1][0] + 0.4), (box[0][1] - 0.4, box[1][1] - 0.4))
        heading = spec.state_names[spec.ray_heading_index]
        state = {spec.position_names[0]: x, spec.position_names[1]: y, heading: rng.uniform(-math.pi, math.pi)}
        obs, _ = env.reset(seed=k, options={"state": state})
        if obs[-spec.n_rays :].min() < spec.collision_margin:
            assert spec.collides(np.array([x, y]))
        _, r, terminated, _, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        p = env.unwrapped.state[[i, j]]
        # QuadTrap-v1 also ends a free step on turnover (|ψ| > 1.4 rad), as a crash
        limit = getattr(env.unwrapped.config, "turnover_angle", None)
        turned = limit is not None and abs(env.unwrapped.state[4]) > limit and spec.classify(p) == 0
        assert r == (spec.collision_reward if turned else spec.reward(p))
        assert terminated == (turned or spec.classify(p) != 0)
        seen.add(r)
    assert len(seen) >= 3


def test_make_vec_routes_and_errors() -> None:
    with pytest.raises(ConfigError) as err:
        make_vec("nope", 2)
    msg = str(err.value)
    assert "\n" not in msg and "'nope'" in msg and all(i in msg for i in OURS) and "gymnasium id" in msg
    with pytest.raises(ConfigError, match="unknown key 'speed'"):
        make_vec(CAR_NAV_ID, 2, config={"speed": 1.0})
    with pytest.raises(ConfigError, match="vectorize"):
        make_vec(CAR_NAV_ID, 2, vectorize="subproc")  # type: ignore[arg-type]
    other = make_vec("Pendulum-v1", 2, seed=1)
    assert isinstance(other, DummyVecEnv) and all(isinstance(e, Monitor) for e in other.envs)
    assert task_spec_of(other) is None and task_spec_of("Pendulum-v1") is None
    with pytest.raises(ConfigError, match="unknown env id"):
        make_env("nope")


def test_task_spec_of_every_form_and_summaries() -> None:
    for env_id in OURS:
        spec = task_spec_of(env_id)
        assert spec is not None and spec.env_id == env_id
        assert task_spec_of(gym.make(env_id)) == spec  # wrapped gymnasium env
        assert task_spec_of(make_vec(env_id, 2)) == spec  # batched
        assert task_spec_of(make_vec(env_id, 2, vectorize="dummy")) == spec
    summaries = envs.env_summaries()
    assert tuple(summaries) == ENV_IDS and all(s and "\n" not in s for s in summaries.values())
    envs.register_envs()  # idempotent
    envs.register_envs()
    assert all(gym.spec(i).max_episode_steps == envs.env_config_class(i)().max_episode_steps for i in ENV_IDS)
    assert envs.suite_env_class("CartPole-v1") is None and envs.suite_env_class("nope") is None


def test_one_registry_gymnasium_builds_the_batch() -> None:
    """The suite's ids are gymnasium's only registry; ``gym.make_vec`` on a numpy task runs its
    vector entry point, the suite's batch, and gives what ``make_vec`` gives."""
    from pgbaselines.envs.vec import BatchedVecEnv

    assert not hasattr(envs, "_ENVS") and ENV_IDS == tuple(i for i in gym.registry if i.startswith("pgbaselines/"))
    assert gym.spec(CAR_NAV_ID).vector_entry_point and gym.spec("pgbaselines/HighwayNav-v1").vector_entry_point is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no missing-autoreset-mode warning from gymnasium
        direct = gym.make_vec(QUAD_TRAP_ID, 3, config={"goal_radius": 1.5})
    assert isinstance(direct, BatchedVecEnv) and direct.config.goal_radius == 1.5
    direct.seed(4)
    assert np.array_equal(direct.reset(), make_vec(QUAD_TRAP_ID, 3, seed=4, config={"goal_radius": 1.5}).reset())
    # a TimeLimit the batch cannot honour: the registered 300 steps under a config of 500
    with pytest.raises(ConfigError, match="max_episode_steps: 300 is shorter than the config's 500"):
        gym.make_vec(CAR_NAV_ID, 2, config={"max_episode_steps": 500})
    long = gym.make_vec(CAR_NAV_ID, 2, config={"max_episode_steps": 500}, max_episode_steps=500)
    assert long.task_spec.max_episode_steps == 500


@pytest.mark.parametrize(("env_id", "suggested"), [
    ("pgbaselines/CarNav-v0", "did you mean pgbaselines/CarNav-v2, pgbaselines/CarNav-v1"),
    ("pgbaselines/quadtrap-v1", "did you mean pgbaselines/QuadTrap-v1"),
    ("CartPole-v9", "did you mean CartPole-v1"),
    ("zzzz", None),
])
def test_one_unknown_id_error_names_close_matches(env_id: str, suggested: str | None) -> None:
    for build in (lambda: make_env(env_id), lambda: make_vec(env_id, 2), lambda: envs.check_env_id(env_id)):
        with pytest.raises(ConfigError) as err:
            build()
        msg = str(err.value)
        assert msg.startswith(f"unknown env id {env_id!r}; ") and "\n" not in msg and all(i in msg for i in OURS)
        assert (suggested in msg) if suggested else "did you mean" not in msg


def test_module_colon_id_imports_the_module_that_registers_the_env(tmp_path, monkeypatch) -> None:
    """gymnasium's ``module:EnvId`` form: a package nobody imported yet registers its env on import
    (here a module written for the test), and every entry point builds it; a module that cannot be
    imported is one ConfigError naming it, and a wrong id after the module names close matches."""
    (tmp_path / "third_party_envs.py").write_text(
        "import gymnasium as gym\n"
        "gym.register(id='ThirdPartyPendulum-v0', entry_point='gymnasium.envs.classic_control:PendulumEnv',\n"
        "             max_episode_steps=7)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    env_id = "third_party_envs:ThirdPartyPendulum-v0"
    assert envs.check_env_id(env_id).id == "ThirdPartyPendulum-v0"
    assert envs.suite_env_class(env_id) is None and not envs.has_batched_core(env_id)
    venv = make_vec(env_id, 2, seed=3)
    assert venv.reset().shape == (2, 3)
    venv.close()
    with pytest.raises(ConfigError, match="'no_such_module_x:Pendulum-v1': cannot import module 'no_such_module_x'"):
        envs.check_env_id("no_such_module_x:Pendulum-v1")
    with pytest.raises(ConfigError, match="unknown env id 'third_party_envs:ThirdPartyPendulm-v0'; did you mean "
                                          "ThirdPartyPendulum-v0"):
        envs.check_env_id("third_party_envs:ThirdPartyPendulm-v0")
    gym.registry.pop("ThirdPartyPendulum-v0")


def test_env_map_png_and_perf_table(tmp_path) -> None:
    from pgbaselines.envs.maps import save_env_map
    from pgbaselines.tools.perf_envs import env_perf_table, format_perf_table

    for env_id in OURS:
        out = save_env_map(env_id, tmp_path / f"{env_id.split('/')[1]}.png", seed=3)
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    rows = env_perf_table(seconds_per_row=0.01, env_ids=(CAR_NAV_ID,))
    assert [(r["mode"], r["n_envs"]) for r in rows] == [("single", 1), ("batched", 1), ("batched", 16),
                                                        ("batched", 64), ("dummy", 64)]
    assert all(r["steps_per_s"] > 0 for r in rows) and rows[-1]["speedup_vs_dummy64"] == 1.0
    assert "batched" in format_perf_table(rows)
