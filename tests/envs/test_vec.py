"""BatchedVecEnv == SB3 DummyVecEnv of single envs (bit for bit), and the VecEnv API around it."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from pgbaselines.envs import make_vec
from pgbaselines.envs.car_nav import CAR_NAV_ID, CarNavEnv
from pgbaselines.envs.quad_trap import QUAD_TRAP_ID, QuadTrapEnv
from pgbaselines.envs.vec import BatchedVecEnv

NOISY_QUAD = {"max_episode_steps": 25, "motor_time_constant": 0.05, "accel_noise_std": 0.5,
              "angular_accel_noise_std": 2.0}


def assert_same_step(a: tuple, b: tuple) -> tuple[int, int]:
    """Equal obs (bits and dtype), rewards, dones and infos (Monitor's wall time aside);
    returns the numbers of (terminations, truncations) in this step."""
    (oa, ra, da, ia), (ob, rb, db, ib) = a, b
    assert oa.dtype == ob.dtype == np.float32 and np.array_equal(oa, ob)
    assert ra.dtype == rb.dtype and np.array_equal(ra, rb)
    assert np.array_equal(da, db)
    term = trunc = 0
    for x, y in zip(ia, ib, strict=True):
        assert set(x) == set(y)
        for key, value in x.items():
            if key == "terminal_observation":
                assert value.dtype == y[key].dtype and np.array_equal(value, y[key])
            elif key == "episode":
                assert (value["r"], value["l"]) == (y[key]["r"], y[key]["l"]) and "t" in value
            else:
                assert value == y[key] and type(value) is type(y[key]), key
        if "terminal_observation" in x:
            trunc += x["TimeLimit.truncated"]
            term += not x["TimeLimit.truncated"]
    return term, trunc


@pytest.mark.parametrize(
    ("env_id", "config"),
    [(CAR_NAV_ID, {"max_episode_steps": 30}), (QUAD_TRAP_ID, {"max_episode_steps": 25}), (QUAD_TRAP_ID, NOISY_QUAD)],
)
def test_batched_equals_sb3_dummy_vec_env(env_id: str, config: dict[str, Any]) -> None:
    n, seed = 6, 11
    batched = make_vec(env_id, n, seed=seed, config=config)
    assert isinstance(batched, BatchedVecEnv)
    # SB3's own route: make_vec_env = DummyVecEnv of Monitor(gym.make(...)), env i seeded seed + i
    ref = make_vec_env(env_id, n_envs=n, seed=seed, env_kwargs={"config": config})
    assert np.array_equal(batched.reset(), ref.reset())
    rng = np.random.default_rng(0)
    ends = np.zeros(2, dtype=int)
    for _ in range(150):
        actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        ends += assert_same_step(batched.step(actions), ref.step(actions))
    assert ends.min() >= 3, ends  # several terminations and truncations, i.e. auto-resets


def test_seeding_reset_options_and_our_dummy_route() -> None:
    a = make_vec(QUAD_TRAP_ID, 3, seed=5)
    b = make_vec(QUAD_TRAP_ID, 3, seed=5, vectorize="dummy")
    assert isinstance(b, DummyVecEnv) and all(isinstance(e, Monitor) for e in b.envs)
    first = a.reset()
    assert np.array_equal(first, b.reset())
    assert np.array_equal(first, make_vec(QUAD_TRAP_ID, 3, seed=5).reset())  # same seed, same starts
    assert not np.array_equal(first, make_vec(QUAD_TRAP_ID, 3, seed=6).reset())
    assert len({tuple(row) for row in first[:, [0, 2]]}) == 3  # copies seeded differently
    for venv in (a, b):
        venv.seed(5)
        assert np.array_equal(venv.reset(), first)  # seed() applies at the next reset
        venv.set_options({"state": {"x": 3.5, "z": 3.3}})  # 5 cm above the trap's top face
    assert np.array_equal(a.reset(), b.reset())
    cut = -np.ones((3, 2), dtype=np.float32)
    trapped = 0
    for _ in range(8):
        step = a.step(cut)
        assert_same_step(step, b.step(cut))
        trapped += sum(i["is_trap"] for i in step[3])
    assert trapped == 3  # all three sank from the placed state into the trap


def test_episode_info_like_monitor() -> None:
    venv = make_vec(CAR_NAV_ID, 2, seed=0, config={"max_episode_steps": 7, "timeout_penalty": -400.0})
    venv.reset()
    for _ in range(7):
        _, rewards, dones, infos = venv.step(np.zeros((2, 2), dtype=np.float32))
    assert dones.all() and rewards.tolist() == [-400.0, -400.0]
    for info in infos:
        assert info["episode"]["r"] == -400.0 and info["episode"]["l"] == 7
        assert info["TimeLimit.truncated"] and info["is_timeout"] and info["terminal_observation"].shape == (13,)


def test_attribute_access_and_env_is_wrapped() -> None:
    venv = make_vec(CAR_NAV_ID, 3, seed=0)
    assert isinstance(venv, VecEnv) and venv.num_envs == 3
    venv.reset()
    specs = venv.get_attr("task_spec")
    assert len(specs) == 3 and specs[0] is venv.task_spec and specs[0].env_id == CAR_NAV_ID
    assert venv.get_attr("render_mode") == [None, None, None]
    states = venv.get_attr("state", indices=[0, 2])
    assert len(states) == 2 and states[0].shape == (5,) and not np.array_equal(states[0], states[1])
    assert venv.get_attr("elapsed_steps") == [0, 0, 0]
    rngs = venv.get_attr("np_random")
    assert len({id(r) for r in rngs}) == 3
    assert venv.env_method("get_wrapper_attr", "config")[0].max_episode_steps == 300
    venv.set_attr("note", 42)
    assert venv.get_attr("note", indices=1) == [42]
    with pytest.raises(ValueError, match="all copies"):
        venv.set_attr("note", 1, indices=[0])
    with pytest.raises(ValueError, match="VecEnv's own reset"):
        venv.env_method("reset")
    assert venv.env_is_wrapped(Monitor) == [True] * 3
    assert venv.has_attr("task_spec") and not venv.has_attr("nope")
    assert venv.get_images() == [None, None, None]


def test_batched_env_trains_with_sb3_ppo() -> None:
    from stable_baselines3 import PPO

    venv = make_vec(QUAD_TRAP_ID, 4, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=128)
    assert len(model.ep_info_buffer) > 0 and {"r", "l", "t"} <= set(model.ep_info_buffer[0])


@pytest.mark.parametrize("env_class", [CarNavEnv, QuadTrapEnv])
def test_rgb_render(env_class: type) -> None:
    venv = BatchedVecEnv(env_class, 2, render_mode="rgb_array")
    venv.reset()
    images = venv.get_images()
    assert len(images) == 2 and images[0].dtype == np.uint8 and images[0].shape[2] == 3
