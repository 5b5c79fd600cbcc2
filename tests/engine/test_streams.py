"""Random streams on both engines: the seeds env copies actually receive once the model is built,
stochastic evaluation from its own generator (independent of the cell, leaving training alone),
and the digests of the seeding schemes."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from pgbaselines.envs.seeding import copy_seeds
from pgbaselines.envs.vec import BatchedVecEnv
from pgbaselines.run.cell import run_cell
from pgbaselines.run.config import EvalConfig, PPOConfig, TrialConfig
from pgbaselines.run.trial import WALL_TIME_COLUMNS, run_trial

SMALL = PPOConfig(n_steps=32, batch_size=32, n_epochs=1)


def _trial(seed: int, engine: str, env_id: str = "pgbaselines/CarNav-v1", scheme: str = "v3", n_envs: int = 4,
           iterations: int = 1, ev: EvalConfig | None = None, env_config: dict | None = None) -> TrialConfig:
    return TrialConfig(experiment="streams", env_id=env_id, baseline="vpi", seed=seed, iterations=iterations,
                       ppo=dataclasses.replace(SMALL, n_envs=n_envs),
                       eval=ev or EvalConfig(every_iterations=0, episodes=2), env_config=env_config,
                       engine=engine, env_seeding=scheme, save_model=False)


@pytest.fixture
def received(monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, list[int | None]]]:
    """(copies, seeds) of every VecEnv reset, as the copies receive them (``VecEnv._seeds``)."""
    log: list[tuple[int, list[int | None]]] = []
    for cls in (BatchedVecEnv, DummyVecEnv):
        original = cls.reset

        def reset(self, original=original):
            log.append((self.num_envs, list(self._seeds)))
            return original(self)

        monkeypatch.setattr(cls, "reset", reset)
    return log


def _train(trials: list[TrialConfig], tmp_path: Path) -> list[Path]:
    folders = []
    for t in trials:
        folders.append(tmp_path / f"{t.engine}-{t.env_seeding}-{t.seed}-{len(trials)}")
        folders[-1].mkdir()
    if trials[0].engine == "vectorized":
        run_cell(trials, folders)
    else:
        for t, folder in zip(trials, folders, strict=True):
            run_trial(t, folder)
    return folders


def _first_training_reset(log: list, copies: int) -> list[int | None]:
    return next(seeds for n, seeds in log if n == copies)


@pytest.mark.parametrize("env_id", ["pgbaselines/CarNav-v1", "Pendulum-v1"])  # a BatchedVecEnv, a DummyVecEnv
@pytest.mark.parametrize("engine", ["sb3", "vectorized"])
def test_every_env_copy_gets_its_own_seed_on_both_engines(engine, env_id, received, tmp_path):
    got = {}
    for seed in (3, 4):
        received.clear()
        _train([_trial(seed, engine, env_id)], tmp_path)
        got[seed] = _first_training_reset(received, 4)
    assert got[3] == copy_seeds(3, 4) and got[4] == copy_seeds(4, 4)
    assert not set(got[3]) & set(got[4]), f"seeds 3 and 4 share env streams on {engine}: {got}"
    if engine == "vectorized":  # both seeds in one cell: copy k · n_envs + i is seed k's copy i
        received.clear()
        _train([_trial(3, engine, env_id), _trial(4, engine, env_id)], tmp_path)
        assert _first_training_reset(received, 8) == got[3] + got[4]


def test_v2_keeps_what_each_engine_ran(received, tmp_path):
    """Under "v2" SB3's set_random_seed reset the sb3 engine's copies to seed + i, while the
    vectorised engine honoured the scheme; both are kept so that such run folders resume."""
    _train([_trial(3, "sb3", scheme="v2")], tmp_path)
    assert _first_training_reset(received, 4) == [3, 4, 5, 6]
    received.clear()
    _train([_trial(3, "vectorized", scheme="v2")], tmp_path)
    assert _first_training_reset(received, 4) == copy_seeds(3, 4, "v2") == copy_seeds(3, 4, "v3")


def _numbers(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return [{k: v for k, v in row.items() if k not in WALL_TIME_COLUMNS} for row in csv.DictReader(fh)]


# QuadTrap with a short time limit and an untrained policy: episodes end at different steps
# (crashes, the trap, the time limit), so a loop over several seeds' episodes outlasts most
QUAD = {"env_id": "pgbaselines/QuadTrap-v1", "env_config": {"max_episode_steps": 60}}
STOCHASTIC = EvalConfig(every_iterations=1, episodes=4, deterministic=False)


@pytest.mark.parametrize("scheme", ["v3", "v2"])
def test_stochastic_evaluation_of_a_seed_does_not_depend_on_its_cell(scheme, tmp_path):
    def eval_rows(seeds: list[int]) -> list[dict[str, str]]:
        trials = [_trial(s, "vectorized", scheme=scheme, n_envs=1, iterations=3, ev=STOCHASTIC, **QUAD)
                  for s in seeds]
        folders = _train(trials, tmp_path)
        return _numbers(folders[seeds.index(7)] / "eval.csv")

    alone, among = eval_rows([7]), eval_rows([0, 3, 7, 11])
    if scheme == "v3":
        assert alone == among
    else:  # the check has power: v2's one generator per seed drew for the cell's longest episode
        assert alone[0] == among[0] and alone != among


@pytest.mark.parametrize("scheme", ["v3", "v2"])
def test_stochastic_evaluation_leaves_sb3_training_alone(scheme, tmp_path):
    def progress(every: int) -> list[dict[str, str]]:
        ev = dataclasses.replace(STOCHASTIC, every_iterations=every)
        trial = _trial(5, "sb3", scheme=scheme, n_envs=1, iterations=3, ev=ev, **QUAD)
        (folder,) = _train([trial], tmp_path / str(every))
        return _numbers(folder / "progress.csv")

    (tmp_path / "1").mkdir(), (tmp_path / "0").mkdir()
    evaluated, not_evaluated = progress(1), progress(0)
    if scheme == "v3":
        assert evaluated == not_evaluated
    else:  # v2 sampled evaluation actions from torch's global generator, the training one
        assert evaluated[0] == not_evaluated[0] and evaluated != not_evaluated


def test_stochastic_evaluation_of_discrete_actions_leaves_sb3_training_alone(tmp_path):
    def run(every: int) -> tuple[list[dict[str, str]], list[dict[str, str]]]:
        ev = EvalConfig(every_iterations=every, episodes=3, deterministic=False)
        (folder,) = _train([_trial(2, "sb3", "CartPole-v1", n_envs=1, iterations=2, ev=ev)], tmp_path / str(every))
        return _numbers(folder / "progress.csv"), _numbers(folder / "eval.csv")

    (tmp_path / "1").mkdir(), (tmp_path / "0").mkdir()
    (evaluated, evals), (not_evaluated, last) = run(1), run(0)
    assert evaluated == not_evaluated and len(evals) == 2 and evals[-1] == last[-1]


def test_stochastic_evaluation_is_stochastic_and_the_same_draws_on_both_engines(tmp_path):
    """Seed 5 before any training (its initial weights are the same on both engines): its
    stochastic evaluation draws the same noise on both, and differs from the deterministic one."""
    import numpy as np

    from pgbaselines.engine.cell import CellTrainer
    from pgbaselines.envs.seeding import evaluation_rng
    from pgbaselines.run.trial import build_model, evaluate_policy_outcomes

    trial = _trial(5, "vectorized", n_envs=1, ev=STOCHASTIC, **QUAD)
    trainer = CellTrainer([build_model(trial)], [5], trial.env_id, trial.env_config, trial.ppo, trial.env_seeding)
    offset = trial.eval.seed_offset
    (vectorized,) = trainer.evaluate(4, offset, False, iteration=7)
    (mean,) = trainer.evaluate(4, offset, True, iteration=7)
    sb3 = evaluate_policy_outcomes(build_model(trial), trial.env_id, 4, 5 + offset, trial.env_config, False,
                                   rng=evaluation_rng(5, 7))
    trainer.close()
    assert vectorized != mean
    np.testing.assert_allclose([sb3[k] for k in sorted(sb3)], [vectorized[k] for k in sorted(vectorized)], rtol=1e-5)


def _digest(engine: str, scheme: str, n_envs: int, deterministic: bool = True) -> str:
    return _trial(0, engine, scheme=scheme, n_envs=n_envs,
                  ev=EvalConfig(deterministic=deterministic)).digest()


@pytest.mark.parametrize(("a", "b", "same"), [
    (("sb3", "v3", 1), ("sb3", "v1", 1), True),  # one copy, deterministic evaluation: v1's trial
    (("vectorized", "v3", 1), ("vectorized", "v2", 1), True),
    (("sb3", "v3", 4), ("sb3", "v2", 4), False),  # the fix: the sb3 engine's copies get v2's seeds now
    (("sb3", "v2", 4), ("sb3", "v1", 4), False),  # kept as it was (the same seeds, another digest)
    (("vectorized", "v3", 4), ("vectorized", "v2", 4), True),  # the vectorised engine honoured v2 already
    (("vectorized", "v3", 1, False), ("vectorized", "v2", 1, False), False),  # its own evaluation noise
    (("sb3", "v3", 1, False), ("sb3", "v1", 1, False), False),
    (("sb3", "v2", 1, False), ("sb3", "v1", 1, False), True),
    (("vectorized", "v3", 4, False), ("vectorized", "v2", 4, False), False),
])
def test_the_digest_changes_exactly_where_the_scheme_changes_the_trial(a, b, same):
    assert (_digest(*a) == _digest(*b)) is same
