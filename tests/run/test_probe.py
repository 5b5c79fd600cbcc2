"""The random-policy probe's episodes: one env copy each, seeded ``seed + j``, in bounded chunks
on an env built copy by copy."""

from __future__ import annotations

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

    def recording(env_id, n_envs, seed=0, *, seeds=None, **kwargs):
        seen.append((n_envs, seed if seeds is None else seeds[0]))
        return make_vec(env_id, n_envs, seed, seeds=seeds, **kwargs)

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
