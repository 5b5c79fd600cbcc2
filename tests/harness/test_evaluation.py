"""``EvaluationEnv`` reuses a trial's evaluation copies: a copy reseeded for the next evaluation
plays the episode a freshly built copy with that seed would, on every kind of env the suite runs
(the numpy tasks' batched core, highway-env, MuJoCo through an adapter, a plain gymnasium id),
also when the last evaluation left copies in the middle of an auto-reset episode."""

from __future__ import annotations

import numpy as np
import pytest

from pgbaselines.harness.evaluation import EvaluationEnv

ENVS = ["pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1", "pgbaselines/HighwayNav-v1", "PointMaze_UMaze-v3",
        "Pendulum-v1"]


def _act(dims: int):
    def act(obs: np.ndarray) -> np.ndarray:  # deterministic, so that only the env decides the episodes
        return np.tanh(np.asarray(obs)[:, :dims] * 3.0)

    return act


def _same(a, b) -> None:
    np.testing.assert_array_equal(a[0], b[0])  # returns
    np.testing.assert_array_equal(a[1], b[1])  # lengths
    assert [np.asarray(i["terminal_observation"]).tolist() for i in a[2]] == \
        [np.asarray(i["terminal_observation"]).tolist() for i in b[2]]


@pytest.mark.parametrize("env_id", ENVS)
def test_reseeded_copies_play_the_episodes_of_fresh_ones(env_id):
    if env_id.startswith("PointMaze"):
        pytest.importorskip("gymnasium_robotics")
    dims = 1 if env_id == "Pendulum-v1" else 2
    used = EvaluationEnv(env_id, None)
    first = used.episodes([7, 8, 9], _act(dims))
    built = used._env
    again = used.episodes([3, 4, 5], _act(dims))
    assert used._env is built  # reseeded, not rebuilt
    fresh = EvaluationEnv(env_id, None)
    _same(again, fresh.episodes([3, 4, 5], _act(dims)))
    _same(used.episodes([7, 8, 9], _act(dims)), first)
    used.close()
    fresh.close()
    assert used._env is None


def test_another_number_of_copies_rebuilds_and_close_is_idempotent():
    env = EvaluationEnv("pgbaselines/CarNav-v1", None)
    env.episodes([0, 1], _act(2))
    two = env._env
    returns, lengths, infos = env.episodes([0, 1, 2], _act(2))
    assert env._env is not two and env._env.num_envs == 3 and len(returns) == len(lengths) == len(infos) == 3
    env.close()
    env.close()
