"""The vectorised engine through the runner: units of work, resume of a cell, the engine keys of
an experiment, digests of older run folders, model files the report loads."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rich.console import Console

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.config import TrialConfig, experiment_from_document, load_experiment
from pgbaselines.run.execute import work_units
from pgbaselines.run.json_files import content_digest
from pgbaselines.run.runner import run_experiment
from pgbaselines.run.store import RunStore
from pgbaselines.run.trial import load_trial_model

QUIET = Console(stderr=True, quiet=True)
DOC = {
    "name": "vec",
    "engine": "vectorized",
    "envs": ["pgbaselines/CarNav-v1"],
    "baselines": ["vpi"],
    "seeds": [0, 1, 2],
    "iterations": 2,
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    "eval": {"every_iterations": 1, "episodes": 2},
}


def test_units_are_cells_chunked_to_fill_the_workers() -> None:
    doc = {**DOC, "envs": ["pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"], "seeds": [0, 1, 2, 3]}
    trials = experiment_from_document(doc).trials()
    units = work_units(trials, workers=1)
    assert sorted(len(u) for u in units) == [4, 4]
    assert all(len({t.env_id for t in u}) == 1 for u in units)
    assert sorted(len(u) for u in work_units(trials, workers=4)) == [2, 2, 2, 2]
    sb3 = experiment_from_document({**doc, "engine": "sb3"}).trials()
    assert [len(u) for u in work_units(sb3, workers=2)] == [1] * 8
    capped = work_units(trials, workers=1, max_cell_seeds=3)
    assert [[t.seed for t in u] for u in capped] == [[0, 1, 2], [3], [0, 1, 2], [3]]
    assert all(len({t.env_id for t in u}) == 1 for u in capped)


@pytest.mark.parametrize(("change", "message"), [
    ({"engine": "jax"}, "engine: 'jax' is not valid; choose one of sb3, vectorized"),
    ({"engine": 3}, "experiment key 'engine' must be a str"),
    ({"env_seeding": "v9"}, "env_seeding: 'v9' is not valid; choose one of v1, v2, v3"),
    ({"engine": "sb3", "device": "cuda"}, "needs engine = 'vectorized'"),
    ({"tensorboard": True}, "tensorboard = true needs engine = 'sb3'"),
])
def test_bad_engine_keys_are_named(change: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        experiment_from_document({**DOC, **change})


def test_discrete_actions_are_refused_before_anything_runs(tmp_path: Path) -> None:
    doc = {**DOC, "envs": ["CartPole-v1"]}
    with pytest.raises(ConfigError, match="engine = 'vectorized' needs a continuous"):
        run_experiment(experiment_from_document(doc), tmp_path / "run", workers=1, console=QUIET)
    assert not (tmp_path / "run").exists()


def test_new_keys_leave_the_digests_of_older_folders_alone() -> None:
    trial = load_experiment("paper", ["engine=sb3"]).trials()[0]
    stored = trial.to_dict()
    older = {k: v for k, v in stored.items() if k not in ("engine", "env_seeding", "device")}
    assert trial.digest() == content_digest(older)  # the hash a folder made before the keys holds
    assert TrialConfig.from_dict(older).env_seeding == "v1" and TrialConfig.from_dict(older).digest() == trial.digest()
    vectorized = load_experiment("paper").trials()[0]
    assert vectorized.digest() != trial.digest() and vectorized.to_dict()["engine"] == "vectorized"
    two_copies = load_experiment("paper", ["engine=sb3", "ppo.n_envs=2"]).trials()[0]
    legacy = TrialConfig.from_dict({**two_copies.to_dict(), "env_seeding": "v1"})
    assert two_copies.digest() != legacy.digest()  # the seeding scheme matters once there are two copies


def test_a_vectorized_grid_resumes_only_its_missing_seeds(tmp_path: Path, csv_numbers) -> None:
    out = tmp_path / "run"
    first = run_experiment(experiment_from_document(DOC), out, workers=1, console=QUIET)
    assert first.failed == [] and len(first.completed) == 3
    result = first.completed[0]
    assert result["cell_seeds"] == 3 and result["wall_seconds"] * 3 == pytest.approx(result["cell_wall_seconds"])
    seed1 = out / "CarNav-v1" / "vpi" / "seed-1"
    kept = {s: (out / "CarNav-v1" / "vpi" / f"seed-{s}" / "result.json").stat().st_mtime_ns for s in (0, 2)}
    before = csv_numbers(seed1 / "progress.csv")
    (seed1 / "result.json").unlink()
    again = run_experiment(experiment_from_document(DOC), out, workers=1, console=QUIET)
    assert len(again.completed) == 1 and again.skipped == 2
    assert csv_numbers(seed1 / "progress.csv") == before  # seed 1 trained alone gives its numbers again
    assert {s: (out / "CarNav-v1" / "vpi" / f"seed-{s}" / "result.json").stat().st_mtime_ns for s in (0, 2)} == kept
    config = json.loads((seed1 / "config.json").read_text())
    trial = TrialConfig.from_dict(config["trial"])
    from pgbaselines.envs import make_vec

    model = load_trial_model(trial, seed1 / "model.zip", make_vec(trial.env_id, 1, seed=0))
    assert model.num_timesteps == 128


def test_kill_9_of_a_cell_loses_nothing_finished(tmp_path: Path) -> None:
    """`kill -9` while a vectorised cell trains; the rerun keeps the finished cell and trains the other."""
    doc = "\n".join([
        'name = "killed"', 'engine = "vectorized"', 'envs = ["pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"]',
        'baselines = ["vpi"]', "seeds = [0, 1]", "iterations = 6",
        "[ppo]", "n_steps = 128", "batch_size = 64", "n_epochs = 2", "[eval]", "every_iterations = 0", "episodes = 2"])
    exp_file = tmp_path / "exp.toml"
    exp_file.write_text(doc + "\n")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "pgbaselines", "run", str(exp_file), "--out", str(out), "--workers", "1",
           "--no-report"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    finished = [out / "CarNav-v1" / "vpi" / f"seed-{s}" / "result.json" for s in (0, 1)]
    started = out / "QuadTrap-v1" / "vpi" / "seed-0" / "progress.csv"
    deadline = time.time() + 120
    while not (all(f.exists() for f in finished) and started.exists()) and time.time() < deadline:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    kept = [f.stat().st_mtime_ns for f in finished]
    store = RunStore(out)
    assert not all((f / "result.json").exists() for f in store.trial_folders())
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert [f.stat().st_mtime_ns for f in finished] == kept
    assert all((f / "result.json").exists() for f in store.trial_folders())
    assert "2 already complete" in done.stderr
