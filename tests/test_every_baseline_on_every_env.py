"""Registry × env smoke grid: every registered baseline trains on every env of the suite through
the runner (store, evaluation, result), at a tiny budget. A new baseline or env joins by
registering itself; nothing here names them."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest
from rich.console import Console

from pgbaselines.baselines import available_baselines
from pgbaselines.envs import ENV_IDS
from pgbaselines.envs.adapters import adapters
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment

BUILT_IN = sorted(available_baselines())  # collected before any test registers a plug-in
# the suite's envs and the adapted third-party ones whose packages are installed (PointMaze with the robotics extra)
ALL_ENVS = (*ENV_IDS, *(env_id for env_id, a in adapters().items() if a.available))
# A V_oc from a handful of short MPC solves, kept even where a 10-step horizon misses the goal:
# enough to exercise the pipeline, not to guide (so it may fail its acceptance check and run anyway).
TINY_OC = {"n_starts": 6, "terminal_samples": 60, "horizon": 10, "keep_unconverged": True, "steps": 60,
           "n_workers": 1, "progress": False, "acceptance_paths": 2, "require_acceptance": False,
           "init_episodes": 2, "init_steps": 50}


def tiny_config(baseline: str, cache_dir: Path) -> dict[str, object]:
    """The tiny V_oc's keys for a baseline whose config has them (every arm holding a V_oc), else {}."""
    keys = {f.name for f in dataclasses.fields(available_baselines()[baseline].Config)}
    if "n_starts" not in keys:
        return {}
    return {k: v for k, v in {**TINY_OC, "cache_dir": str(cache_dir)}.items() if k in keys}


@pytest.mark.parametrize("engine", ["sb3", "vectorized"])
@pytest.mark.parametrize("env_id", ALL_ENVS)
@pytest.mark.parametrize("baseline", BUILT_IN)
def test_baseline_trains_on_env_through_the_runner(baseline: str, env_id: str, engine: str, tmp_path: Path) -> None:
    seeds = [0] if engine == "sb3" else [0, 1]  # the vectorised engine stacks two seeds
    doc = {
        "name": "smoke",
        "engine": engine,
        "envs": [env_id],
        "baselines": [baseline],
        "seeds": seeds,
        "iterations": 2,
        "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
        "eval": {"every_iterations": 2, "episodes": 1},
        "save_model": False,
    }
    if config := tiny_config(baseline, tmp_path / "oc-cache"):
        doc["baseline"] = {baseline: config}
    summary = run_experiment(experiment_from_document(doc), tmp_path / "run", workers=1,
                             console=Console(stderr=True, quiet=True))
    assert summary.failed == [] and len(summary.completed) == len(seeds)
    (result_file,) = (tmp_path / "run").glob("*/*/seed-0/result.json")
    result = json.loads(result_file.read_text())
    assert result["timesteps"] == 128 and result["baseline"] == baseline and result["env_id"] == env_id
    rates = [result[k] for k in ("success_rate", "trap_rate", "collision_rate", "timeout_rate")]
    assert all(0.0 <= r <= 1.0 for r in rates) and math.isclose(sum(rates), 1.0)
    progress = (result_file.parent / "progress.csv").read_text().splitlines()
    header = progress[0].split(",")
    assert len(progress) == 3  # header + one row per iteration
    last = dict(zip(header, progress[-1].split(","), strict=True))
    for key in ("advantage/p5", "advantage/p50", "advantage/p95", "pg/variance"):
        assert math.isfinite(float(last[key])), key
