"""Every registered baseline on the vectorised engine: a seed's numbers do not depend on the
other seeds of its cell (batched baselines and those whose hooks run seed by seed alike), and
``is_batched`` says which path a baseline takes."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest

from pgbaselines.baselines import available_baselines, get_baseline_class
from pgbaselines.run.cell import run_cell
from pgbaselines.run.config import EvalConfig, PPOConfig, TrialConfig

BUILT_IN = sorted(available_baselines())
TINY_OC = {"n_starts": 6, "terminal_samples": 60, "horizon": 10, "keep_unconverged": True, "steps": 60,
           "n_workers": 1, "progress": False, "acceptance_paths": 2, "require_acceptance": False}
VOLATILE = ("time/wall_seconds", "train/update_seconds")


@pytest.fixture(scope="module")
def oc_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("oc-cache")


def _numbers(baseline: str, seeds: list[int], root: Path, oc_cache: Path) -> dict[int, list[dict[str, str]]]:
    config = {**TINY_OC, "cache_dir": str(oc_cache)} if baseline == "oc" else {}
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
    assert flags["vpi"] and flags["oc"]
    assert not flags["stein"] and not flags["qprop"]  # own actor loss; Q-Prop feeds its replay by callback
