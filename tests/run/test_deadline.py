"""``run --stop-after``: the duration forms, and a run that stops starting units once its
budget has passed, saves what it ran, says so (exit code 3) and resumes with the rest."""

from __future__ import annotations

import json

import pytest
from rich.console import Console
from typer.testing import CliRunner

from pgbaselines.cli import app
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.deadline import Deadline, parse_duration
from pgbaselines.run.runner import run_experiment
from pgbaselines.run.store import RunStore

QUIET = Console(stderr=True, quiet=True)
DOC = {"name": "budget", "envs": ["Pendulum-v1"], "baselines": ["vpi"], "seeds": [0, 1, 2], "iterations": 1,
       "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1}, "eval": {"every_iterations": 0, "episodes": 1}}


@pytest.mark.parametrize(("text", "seconds"), [
    ("90m", 5400.0), ("2h30m", 9000.0), ("1.5h", 5400.0), ("3600s", 3600.0), ("3600", 3600.0),
    ("1h 2m 3s", 3723.0), ("0.5S", 0.5), (" 45s ", 45.0),
])
def test_durations(text, seconds):
    assert parse_duration(text) == seconds


@pytest.mark.parametrize("text", ["", "0", "0s", "-5m", "5x", "m", "30m2h", "1h1h", "1e3", "nan", "inf", "9000h",
                                  "1,5h", "h30"])
def test_bad_durations_are_one_line_naming_the_valid_forms(text):
    with pytest.raises(ConfigError, match=r"--stop-after must be a duration such as 90m"):
        parse_duration(text)


def test_deadline():
    assert not Deadline().passed() and not Deadline(3600.0).passed()
    assert Deadline(1e-9, started=0.0).passed()
    assert Deadline().remaining() is None and Deadline(1e-9, started=0.0).remaining() == 0.0
    assert 3599.0 < Deadline(3600.0).remaining() <= 3600.0


@pytest.mark.parametrize("workers", [1, 2])
def test_a_passed_budget_starts_nothing_more_and_a_rerun_finishes(tmp_path, workers):
    experiment = experiment_from_document(DOC)
    # A budget that has passed before any unit starts: each worker's first unit still runs (every
    # invocation makes progress), no other starts.
    summary = run_experiment(experiment, tmp_path, workers=workers, console=QUIET, command=["t"], stop_after=1e-9)
    assert len(summary.completed) == workers and summary.left == 3 - workers and not summary.failed
    store = RunStore(tmp_path)
    assert sum(store.is_complete(t) for t in experiment.trials()) == workers
    assert len(store.trial_folders()) == workers  # nothing begun for the trials left
    invocation = json.loads((tmp_path / "run.json").read_text())["invocations"][-1]
    assert (invocation["trials_run"], invocation["trials_left"]) == (workers, 3 - workers)
    rest = run_experiment(experiment, tmp_path, workers=workers, console=QUIET, command=["t"])
    assert (rest.skipped, len(rest.completed), rest.left) == (workers, 3 - workers, 0)


def test_the_command_line_says_what_is_left_and_exits_3(tmp_path):
    import tomli_w

    exp = tmp_path / "exp.toml"
    exp.write_text(tomli_w.dumps(DOC))
    args = ["run", str(exp), "--out", str(tmp_path / "run"), "--workers", "1", "--no-report"]
    result = CliRunner().invoke(app, [*args, "--stop-after", "0.000001s"])
    assert result.exit_code == 3, result.stderr
    assert "stopped: --stop-after 0.000001s had passed with 2 trial(s) not started; rerun" in result.stderr
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0 and "2 trial(s) run, 1 already complete" in result.stderr, result.stderr


@pytest.mark.parametrize(("extra", "message"), [
    (["--stop-after", "soon"], "--stop-after must be a duration such as 90m"),
    (["--stop-after", "1h", "--backend", "ray"], "--stop-after works with the local backend only"),
])
def test_bad_stop_after_is_refused_before_anything_is_written(tmp_path, extra, message):
    result = CliRunner().invoke(app, ["run", "quick", "--out", str(tmp_path / "run"), *extra])
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "run").exists()
