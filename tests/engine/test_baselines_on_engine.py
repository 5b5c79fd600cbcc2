"""Every registered baseline on the vectorised engine: a seed's numbers do not depend on the
other seeds of its cell (batched baselines and those whose hooks run seed by seed alike), and
``is_batched`` says which path a baseline takes."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pgbaselines.baselines import Baseline, available_baselines, get_baseline_class
from pgbaselines.run.cell import run_cell
from pgbaselines.run.config import EvalConfig, PPOConfig, TrialConfig

BUILT_IN = sorted(available_baselines())
TINY_OC = {"n_starts": 6, "terminal_samples": 60, "horizon": 10, "keep_unconverged": True, "steps": 60,
           "n_workers": 1, "progress": False, "acceptance_paths": 2, "require_acceptance": False,
           "init_episodes": 2, "init_steps": 50}


def tiny_config(baseline: str, cache_dir: Path) -> dict[str, object]:
    """The tiny V_oc's keys for a baseline whose config has them (every arm holding a V_oc), else {}."""
    keys = {f.name for f in dataclasses.fields(get_baseline_class(baseline).Config)}
    if "n_starts" not in keys:
        return {}
    return {k: v for k, v in {**TINY_OC, "cache_dir": str(cache_dir)}.items() if k in keys}
VOLATILE = ("time/wall_seconds", "train/update_seconds")


@pytest.fixture(scope="module")
def oc_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("oc-cache")


def _numbers(baseline: str, seeds: list[int], root: Path, oc_cache: Path) -> dict[int, list[dict[str, str]]]:
    config = tiny_config(baseline, oc_cache)
    trials = [TrialConfig(experiment="t", env_id="pgbaselines/CarNav-v1", baseline=baseline, seed=s, iterations=2,
                          ppo=dataclasses.replace(PPOConfig(), n_steps=64, batch_size=32, n_epochs=2),
                          eval=EvalConfig(every_iterations=2, episodes=2), baseline_config=config,
                          engine="vectorized", save_model=False) for s in seeds]
    folders = [root / "-".join(map(str, seeds)) / f"seed-{s}" for s in seeds]
    for folder in folders:
        folder.mkdir(parents=True)
    run_cell(trials, folders)
    out = {}
    for seed, folder in zip(seeds, folders, strict=True):
        rows = []
        for name in ("progress.csv", "eval.csv"):
            with (folder / name).open() as fh:
                rows += [{k: v for k, v in r.items() if k not in VOLATILE} for r in csv.DictReader(fh)]
        out[seed] = rows
    return out


@pytest.mark.parametrize("baseline", BUILT_IN)
def test_seed_alone_equals_seed_in_its_cell(baseline: str, tmp_path: Path, oc_cache: Path) -> None:
    alone = _numbers(baseline, [2], tmp_path, oc_cache)
    together = _numbers(baseline, [0, 2, 5], tmp_path, oc_cache)
    assert alone[2] == together[2]
    assert together[0] != together[2]


def test_batched_flags() -> None:
    flags = {name: get_baseline_class(name).is_batched() for name in BUILT_IN}
    assert all(flags[name] for name in ("vpi", "oc", "stein", "qprop"))  # stein and qprop by their seed groups

    class PerSeed(Baseline):  # an own actor loss and no batched form: hooks seed by seed
        def policy_loss(self, mb: object) -> object:
            return mb.clipped_surrogate

    assert not PerSeed.is_batched()


# groups that call each seed's own hooks but compute every seed's advantages in one call (``OCSeedGroup``)
OWN_ADVANTAGES = ["oc"]


@pytest.mark.parametrize("baseline", OWN_ADVANTAGES)
def test_a_groups_advantages_equal_each_seeds_own(baseline: str, oc_cache: Path) -> None:
    from pgbaselines.baselines import SeedRollouts, compute_gae
    from pgbaselines.engine.cell import CellTrainer
    from pgbaselines.run.trial import build_model

    config = tiny_config(baseline, oc_cache)
    trials = [TrialConfig(experiment="t", env_id="pgbaselines/QuadTrap-v1", baseline=baseline, seed=s, iterations=1,
                          ppo=dataclasses.replace(PPOConfig(), n_steps=128, batch_size=32),
                          eval=EvalConfig(), baseline_config=config, engine="vectorized",
                          env_config={"max_episode_steps": 30}) for s in (0, 1, 2)]
    first = trials[0]
    trainer = CellTrainer([build_model(t) for t in trials], [0, 1, 2], first.env_id, first.env_config, first.ppo, "v2")
    r = trainer.collector.collect()
    adv = compute_gae(r.rewards, r.values, r.episode_starts, r.last_values, r.last_dones, trainer.gamma,
                      trainer.gae_lambda)
    rollouts = trainer._seed_rollouts(r, adv, adv + r.values)
    assert sum(len(t) for t in r.truncations) > 0  # the time limit cut episodes: the truncation path runs
    for b, ro in zip(trainer.baselines, rollouts, strict=True):
        b.fit_before_update(ro)
    together = trainer.group.advantages(SeedRollouts.of(rollouts))
    one_by_one = [b.advantages(ro) for b, ro in zip(trainer.baselines, rollouts, strict=True)]
    assert all(np.array_equal(a, b) for a, b in zip(together, one_by_one, strict=True))


def test_the_engine_refuses_a_baseline_with_rollout_callbacks(monkeypatch: pytest.MonkeyPatch) -> None:
    """SB3 callbacks run on the sb3 engine only: the vectorised engine names the baseline."""
    from pgbaselines.core.config_tools import ConfigError
    from pgbaselines.engine.cell import CellTrainer
    from pgbaselines.run.trial import build_model

    trial = TrialConfig(experiment="t", env_id="pgbaselines/CarNav-v1", baseline="vpi", seed=0, iterations=1,
                        ppo=dataclasses.replace(PPOConfig(), n_steps=64, batch_size=32), eval=EvalConfig(),
                        engine="vectorized")
    model = build_model(trial)
    monkeypatch.setattr(type(model.baseline), "callbacks", lambda self: [])
    with pytest.raises(ConfigError, match="'vpi' has rollout callbacks"):
        CellTrainer([model], [0], trial.env_id, None, trial.ppo, "v2")
