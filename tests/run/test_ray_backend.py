"""The Ray backend on a real local Ray instance: same results as the local pool, resumable."""

from __future__ import annotations

from pathlib import Path

import pytest
from rich.console import Console

from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment

ray = pytest.importorskip("ray", reason="the `ray` extra is not installed (pip install -e '.[ray]')")

QUIET = Console(stderr=True, quiet=True)
DOC = {
    "name": "ray-tiny",
    "envs": ["Pendulum-v1"],
    "baselines": ["vpi"],
    "seeds": [0, 1],
    "iterations": 2,
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    "eval": {"every_iterations": 0, "episodes": 2},
    "save_model": False,
}



@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ray_matches_local_and_resumes(tmp_path, local_ray, csv_numbers):
    exp = experiment_from_document(DOC)
    run_experiment(exp, tmp_path / "local", workers=1, console=QUIET)
    summary = run_experiment(exp, tmp_path / "ray", backend="ray", console=QUIET)
    assert len(summary.completed) == 2 and not summary.failed
    for seed in (0, 1):
        rel = Path(f"Pendulum-v1/vpi/seed-{seed}")
        local, on_ray = tmp_path / "local" / rel / "progress.csv", tmp_path / "ray" / rel / "progress.csv"
        assert csv_numbers(local) == csv_numbers(on_ray)
    # Interrupted on Ray (one trial lost) → resumes on the local backend, and vice versa.
    (tmp_path / "ray" / "Pendulum-v1/vpi/seed-1/result.json").unlink()
    summary = run_experiment(exp, tmp_path / "ray", workers=1, console=QUIET)
    assert (summary.skipped, len(summary.completed)) == (1, 1)
    (tmp_path / "local" / "Pendulum-v1/vpi/seed-0/result.json").unlink()
    summary = run_experiment(exp, tmp_path / "local", backend="ray", console=QUIET)
    assert (summary.skipped, len(summary.completed)) == (1, 1)
