"""What ``run`` shows: the done line's return and only the rates the env defines; the bar's
iterations counted from the running trials' progress.csv, with an ETA from the first one on."""

from __future__ import annotations

from pathlib import Path

import pytest
from rich.console import Console

from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.display import ProgressFile, RunDisplay, describe, outcome_columns
from pgbaselines.run.runner import run_experiment


def test_a_progress_file_is_counted_as_it_grows_and_anew_when_restarted(tmp_path: Path) -> None:
    path = tmp_path / "progress.csv"
    counter = ProgressFile(path)
    assert counter.iterations() == 0  # not written yet
    path.write_text("iteration,x\n")
    assert counter.iterations() == 0
    with path.open("a") as fh:
        fh.write("1,0.5\n2,0.25\n")
    assert counter.iterations() == 2
    with path.open("a") as fh:
        fh.write("3,0.125\n")
    assert counter.iterations() == 3
    path.write_text("iteration,x\n1,9\n")  # the trial began again from scratch
    assert counter.iterations() == 1


@pytest.mark.parametrize(("env_id", "columns"), [
    ("Pendulum-v1", ()),
    ("pgbaselines/CarNav-v1", ("success_rate", "collision_rate")),
    ("pgbaselines/QuadTrap-v1", ("success_rate", "trap_rate", "collision_rate")),
])
def test_the_rates_shown_are_those_the_env_defines(env_id: str, columns: tuple[str, ...]) -> None:
    assert outcome_columns(env_id, None) == columns


def test_the_done_line_gives_the_return_first() -> None:
    result = {"return": -3.25, "success_rate": 0.5, "trap_rate": 0.0, "collision_rate": 0.25, "wall_seconds": 7.2}
    assert describe(result, ("success_rate", "collision_rate")) == "return=-3.25 success=0.50 collision=0.25 (7 s)"
    assert describe(result, ()) == "return=-3.25 (7 s)"


def test_a_plain_gymnasium_env_prints_its_return_and_no_rate(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    doc = {"name": "pendulum", "engine": "vectorized", "envs": ["Pendulum-v1"], "baselines": ["vpi"], "seeds": [0, 1],
           "iterations": 1, "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
           "eval": {"every_iterations": 0, "episodes": 1}}
    summary = run_experiment(experiment_from_document(doc), tmp_path / "run", workers=1, console=Console(stderr=True))
    assert summary.failed == []
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("done ")]
    assert len(lines) == 2
    for line in lines:
        assert "return=" in line and "rate" not in line and "success" not in line and "collision" not in line


def test_the_bar_moves_with_the_iterations_of_running_trials(tmp_path: Path) -> None:
    doc = {"name": "bar", "envs": ["pgbaselines/CarNav-v1"], "baselines": ["vpi"], "seeds": [0, 1], "iterations": 4}
    trials = experiment_from_document(doc).trials()
    display = RunDisplay(trials, lambda t: tmp_path / f"seed-{t.seed}", Console(stderr=True, quiet=True))
    task = display.progress.tasks[0]
    assert task.total == 8 and task.fields["eta"] == "–"
    (tmp_path / "seed-0").mkdir()
    display.started(trials[0])
    (tmp_path / "seed-0" / "progress.csv").write_text("iteration\n1\n")
    display.poll()
    assert task.completed == 1 and task.fields["eta"] != "–" and task.fields["running"] == 1
    display.finished(trials[0], "seed-0", True, "")
    assert task.completed == 4 and task.fields["trials"] == "1/2" and task.fields["running"] == 0
