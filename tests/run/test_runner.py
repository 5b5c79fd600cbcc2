"""The grid runner and store: end to end, resume after a crash, determinism, refusals."""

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
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment
from pgbaselines.run.store import RunStore

QUIET = Console(stderr=True, quiet=True)
DOC = {
    "name": "tiny",
    "envs": ["Pendulum-v1"],
    "baselines": ["vpi"],
    "seeds": [0, 1],
    "iterations": 2,
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    "eval": {"every_iterations": 1, "episodes": 2},
}



def test_two_trial_grid_end_to_end(tmp_path, csv_numbers):
    summary = run_experiment(experiment_from_document(DOC), tmp_path, workers=1, console=QUIET, command=["test"])
    assert (summary.total, summary.skipped, len(summary.completed), summary.failed) == (2, 0, 2, [])
    for seed in (0, 1):
        folder = tmp_path / "Pendulum-v1" / "vpi" / f"seed-{seed}"
        for name in ("config.json", "progress.csv", "eval.csv", "result.json", "model.zip"):
            assert (folder / name).is_file(), name
        rows = csv_numbers(folder / "progress.csv")
        assert [r["iteration"] for r in rows] == ["1", "2"]
        assert {"advantage/p5", "advantage/p95", "pg/variance", "rollout/episodes"} <= set(rows[0])
        result = json.loads((folder / "result.json").read_text())
        assert result["timesteps"] == 128 and result["seed"] == seed
    run_info = json.loads((tmp_path / "run.json").read_text())
    invocation = run_info["invocations"][0]
    assert invocation["command"] == ["test"] and "torch" in invocation["packages"] and invocation["git_revision"]
    assert (tmp_path / "experiment.toml").read_text().startswith('name = "tiny"')


def test_rerun_skips_complete_trials_and_redoes_half_written_ones(tmp_path, csv_numbers):
    exp = experiment_from_document(DOC)
    run_experiment(exp, tmp_path, workers=1, console=QUIET)
    seed0 = tmp_path / "Pendulum-v1" / "vpi" / "seed-0"
    seed1 = tmp_path / "Pendulum-v1" / "vpi" / "seed-1"
    kept = (seed0 / "result.json").stat().st_mtime_ns
    # Simulate a crash half-way through seed 1: no result.json, a truncated progress.csv.
    (seed1 / "result.json").unlink()
    before = csv_numbers(seed1 / "progress.csv")
    with (seed1 / "progress.csv").open("a") as fh:
        fh.write("3,garbage")
    summary = run_experiment(exp, tmp_path, workers=1, console=QUIET)
    assert summary.skipped == 1 and len(summary.completed) == 1
    assert (seed0 / "result.json").stat().st_mtime_ns == kept
    assert csv_numbers(seed1 / "progress.csv") == before  # redone from scratch, same numbers


def test_same_config_gives_identical_progresscsv_numbers(tmp_path, csv_numbers):
    exp = experiment_from_document({**DOC, "seeds": [3]})
    run_experiment(exp, tmp_path / "a", workers=1, console=QUIET)
    run_experiment(exp, tmp_path / "b", workers=1, console=QUIET)
    rel = Path("Pendulum-v1/vpi/seed-3")
    assert csv_numbers(tmp_path / "a" / rel / "progress.csv") == csv_numbers(tmp_path / "b" / rel / "progress.csv")
    assert csv_numbers(tmp_path / "a" / rel / "eval.csv") == csv_numbers(tmp_path / "b" / rel / "eval.csv")


def test_process_pool_matches_in_process(tmp_path, csv_numbers):
    exp = experiment_from_document(DOC)
    run_experiment(exp, tmp_path / "one", workers=1, console=QUIET)
    run_experiment(exp, tmp_path / "two", workers=2, console=QUIET)
    for seed in (0, 1):
        rel = Path(f"Pendulum-v1/vpi/seed-{seed}/progress.csv")
        assert csv_numbers(tmp_path / "one" / rel) == csv_numbers(tmp_path / "two" / rel)


def test_folder_with_another_experiment_is_refused_unless_forced(tmp_path):
    run_experiment(experiment_from_document({**DOC, "seeds": [0]}), tmp_path, workers=1, console=QUIET)
    other = experiment_from_document({**DOC, "seeds": [0], "iterations": 1})
    with pytest.raises(ConfigError, match="holds a different experiment"):
        run_experiment(other, tmp_path, workers=1, console=QUIET)
    summary = run_experiment(other, tmp_path, workers=1, console=QUIET, force=True)
    assert len(summary.completed) == 1  # the digest changed, so the trial is redone


def test_a_change_of_what_only_the_report_reads_resumes_and_is_recorded(tmp_path):
    """New bootstrap replicates (or claims, or excluded seeds) on a finished run: the trials are
    the same, nothing is redone, and experiment.toml records the new value for the report."""
    run_experiment(experiment_from_document({**DOC, "seeds": [0]}), tmp_path, workers=1, console=QUIET)
    result = tmp_path / "Pendulum-v1" / "vpi" / "seed-0" / "result.json"
    kept = result.stat().st_mtime_ns
    summary = run_experiment(experiment_from_document({**DOC, "seeds": [0], "bootstrap_reps": 1000}), tmp_path,
                             workers=1, console=QUIET)
    assert summary.skipped == 1 and not summary.completed and result.stat().st_mtime_ns == kept
    assert "bootstrap_reps = 1000" in (tmp_path / "experiment.toml").read_text()


def test_kill_9_of_the_process_group_then_resume(tmp_path):
    """`kill -9` of the whole `pgbaselines run` process group mid-grid; the rerun finishes it."""
    exp_file = tmp_path / "exp.toml"
    exp_file.write_text(
        'name = "killed"\nenvs = ["Pendulum-v1"]\nbaselines = ["vpi"]\nseeds = [0, 1, 2]\niterations = 6\n'
        "[ppo]\nn_steps = 128\nbatch_size = 64\nn_epochs = 2\n[eval]\nevery_iterations = 0\nepisodes = 2\n"
    )
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "pgbaselines", "run", str(exp_file), "--out", str(out), "--workers", "1"]
    cmd.append("--no-report")
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "Pendulum-v1" / "vpi" / "seed-0" / "result.json"
    store = RunStore(out)

    def progress_recorded() -> bool:
        invocations = store.run_info().get("invocations", []) if (out / "run.json").exists() else []
        return bool(invocations) and invocations[-1].get("trials_done", 0) >= 1

    deadline = time.time() + 120
    while not (first.exists() and progress_recorded()) and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert first.exists()
    # The killed invocation never finished, but it tells how far it got and how long it ran.
    (killed,) = store.run_info()["invocations"]
    assert "wall_seconds" not in killed and killed["trials_done"] >= 1 and killed["wall_seconds_so_far"] > 0
    kept = first.stat().st_mtime_ns
    incomplete = [f for f in store.trial_folders() if not (f / "result.json").exists()]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert first.stat().st_mtime_ns == kept
    assert all((out / "Pendulum-v1" / "vpi" / f"seed-{s}" / "result.json").exists() for s in (0, 1, 2))
    assert "already complete" in done.stderr
    killed, resumed = store.run_info()["invocations"]
    assert "wall_seconds" not in killed and resumed["trials_run"] <= 3 - killed["trials_done"]
    del incomplete


def test_tensorboard_option_logs_the_per_iteration_metrics(tmp_path):
    pytest.importorskip("tensorboard", reason="the `tensorboard` extra is not installed")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    exp = experiment_from_document({**DOC, "seeds": [0], "tensorboard": True, "save_model": False})
    run_experiment(exp, tmp_path, workers=1, console=QUIET)
    (events,) = (tmp_path / "Pendulum-v1" / "vpi" / "seed-0" / "tensorboard").rglob("events.out.tfevents.*")
    accumulator = EventAccumulator(str(events.parent))
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    assert {"advantage/p95", "pg/variance", "train/policy_gradient_loss"} <= tags


def test_alias_baseline_runs_into_its_own_folder(tmp_path, csv_numbers):
    doc = {**DOC, "seeds": [0], "baselines": ["vpi", "vpi-again"], "baseline": {"vpi-again": {"use": "vpi"}}}
    summary = run_experiment(experiment_from_document(doc), tmp_path, workers=1, console=QUIET)
    assert sorted(r["baseline"] for r in summary.completed) == ["vpi", "vpi-again"]
    # The same registered baseline with the same config and seed gives the same numbers.
    same = [csv_numbers(tmp_path / "Pendulum-v1" / name / "seed-0" / "progress.csv") for name in ("vpi", "vpi-again")]
    assert same[0] == same[1]
