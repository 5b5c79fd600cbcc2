"""The random-policy probe's episodes: one env copy each, seeded ``seed + j``, in bounded chunks
on an env built copy by copy."""

from __future__ import annotations

import numpy as np
import pytest

import pgbaselines.envs as envs
from pgbaselines.run import probe
from pgbaselines.run.config import load_experiment

CAR = "pgbaselines/CarNav-v1"


@pytest.mark.parametrize(("batched", "calls"), [
    (True, [(5, 100)]),
    (False, [(2, 100), (1, 104)]),  # the two copies are reseeded for episodes 2 and 3
])
def test_the_probe_runs_its_copies_in_chunks_unless_the_env_is_batched(monkeypatch, batched, calls):
    seen = []
    make_vec = envs.make_vec

    def recording(env_id, n_envs, seed=0, **kwargs):
        seen.append((n_envs, seed))
        return make_vec(env_id, n_envs, seed, **kwargs)

    monkeypatch.setattr(envs, "make_vec", recording)
    monkeypatch.setattr(envs, "has_batched_core", lambda env_id: batched)
    monkeypatch.setattr(probe, "PROBE_CHUNK", 2)
    trial = probe.probe_trial(load_experiment("quick", ["iterations=1"], None, None, None), CAR)
    rates = probe.random_policy_outcomes(trial, 5, seed=100)
    assert seen == calls
    assert rates["episodes"] == 5.0
    assert sum(rates[k] for k in (*probe.OUTCOMES, "other")) == pytest.approx(1.0)
    assert 1.0 <= rates["length"] <= 400.0


def test_only_the_suites_numpy_tasks_have_a_batched_core():
    assert envs.has_batched_core(CAR) and envs.has_batched_core("pgbaselines/QuadTrap-v1")
    assert not envs.has_batched_core("CartPole-v1")  # a gymnasium VectorEnv, which SB3 cannot drive


@pytest.mark.parametrize("env_id", [CAR, "PointMaze_UMaze-v3"])
def test_reseeded_copies_give_the_episodes_of_fresh_ones(env_id):
    """The probe reuses a chunk's copies for the next chunk: a reset with a seed must start the
    same episode a freshly built copy with that seed would."""
    if env_id.startswith("PointMaze"):
        pytest.importorskip("gymnasium_robotics")
    from pgbaselines.harness.evaluation import first_episodes

    def act(obs):  # deterministic, so that only the env decides the episodes
        return np.tanh(obs[:, :2] * 3.0)

    used = envs.make_vec(env_id, 2, seed=7, vectorize="dummy")
    first_episodes(used, act, close=False)
    used.seed(9)
    again = first_episodes(used, act)
    fresh = first_episodes(envs.make_vec(env_id, 2, seed=9, vectorize="dummy"), act)
    for a, b in zip(again[:2], fresh[:2], strict=True):
        np.testing.assert_array_equal(a, b)
    assert [i.get("terminal_observation").tolist() for i in again[2]] == \
        [i.get("terminal_observation").tolist() for i in fresh[2]]
