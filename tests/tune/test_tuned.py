"""From tuned settings to results: tune → tuned.toml → run → report, at a tiny budget."""

from __future__ import annotations

import tomllib

import optuna
import tomli_w
from rich.console import Console
from typer.testing import CliRunner

from pgbaselines.cli import app
from pgbaselines.report.build import write_report
from pgbaselines.run.config import load_experiment
from pgbaselines.run.runner import run_experiment

QUIET = Console(stderr=True, quiet=True)


def test_tuned_experiment_round_trip(tmp_path, tiny):
    exp_file = tmp_path / "exp.toml"
    exp_file.write_text(tomli_w.dumps(tiny))
    out = tmp_path / "tune"
    result = CliRunner().invoke(app, ["tune", str(exp_file), "--out", str(out), "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert "budget parity on Pendulum-v1: vpi, stein each get 3 trials × 2 seeds" in result.stderr
    tuned_file = out / "tuned.toml"
    doc = tomllib.loads(tuned_file.read_text())
    assert doc["baselines"] == ["vpi", "vpi-tuned", "stein", "stein-tuned"]
    assert doc["seeds"] == [0, 1] and doc["tuned"]["pairs"] == {"vpi-tuned": "vpi", "stein-tuned": "stein"}

    # each tuned cell runs with its study's best settings; the default cells with the experiment's
    exp = load_experiment(str(tuned_file))
    trials = {t.baseline: t for t in exp.trials() if t.seed == 0}
    storage = f"sqlite:///{out / 'studies.db'}"
    stein = optuna.load_study(study_name="tiny-tune/Pendulum-v1/stein", storage=storage)
    best = max((t for t in stein.trials if t.value is not None), key=lambda t: (t.value, -t.number))
    assert doc["tuned"]["best"]["Pendulum-v1"]["stein"]["trial"] == best.number
    assert trials["stein-tuned"].ppo.learning_rate == best.params["ppo.learning_rate"]
    assert trials["stein-tuned"].baseline_config.phi_lr == best.params["baseline.phi_lr"]
    assert trials["stein-tuned"].baseline_config.phi_steps == 2 and trials["stein-tuned"].baseline_class == "stein"
    assert (trials["stein"].ppo.learning_rate, trials["stein"].baseline_config.phi_lr) == (3e-4, 5e-4)
    vpi = optuna.load_study(study_name="tiny-tune/Pendulum-v1/vpi", storage=storage)
    assert trials["vpi-tuned"].ppo.learning_rate == vpi.trials[doc["tuned"]["best"]["Pendulum-v1"]["vpi"]["trial"]
                                                                ].params["ppo.learning_rate"]
    assert (out / "tuning" / "trials.csv").read_text().count("\nPendulum-v1,") == 6

    run_dir = tmp_path / "eval"
    summary = run_experiment(exp, run_dir, workers=1, console=QUIET, command=["test"])
    assert len(summary.completed) == 8 and not summary.failed
    report = write_report(run_dir, tmp_path / "report", reps=200, maps=False)
    text = report.read_text()
    section = text[text.index("## Default against tuned settings"):]
    assert "P(tuned > default), final return" in section and "| **stein** | 2/2 |" in section
    assert "seeds/arm" in section  # the power of each tuned-vs-default comparison
    assert "phi_lr = " in section and "ppo.learning_rate = " in section
    for figure in ("tuning_history_Pendulum-v1.png", "tuning_importances_Pendulum-v1.png"):
        assert f"figures/{figure}" in section and (tmp_path / "report" / "figures" / figure).is_file()
    assert (tmp_path / "report" / "tuning_trials.csv").is_file()
    again = write_report(run_dir, tmp_path / "report2", reps=200, maps=False)
    assert again.read_text() == text  # regenerating gives the same report


def test_rerunning_a_finished_tuning_changes_nothing(tmp_path, tiny):
    tiny["tune"]["trials"] = 1
    exp_file = tmp_path / "exp.toml"
    exp_file.write_text(tomli_w.dumps(tiny))
    args = ["tune", str(exp_file), "--out", str(tmp_path / "tune"), "--workers", "1"]
    assert CliRunner().invoke(app, args).exit_code == 0
    first = (tmp_path / "tune" / "tuned.toml").read_text()
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0 and "trial 0 complete" not in again.stderr  # nothing reran
    assert (tmp_path / "tune" / "tuned.toml").read_text() == first


def test_tuned_toml_runs_on_the_engine_the_tuning_trained_on(tmp_path, tiny):
    tiny["tune"]["trials"] = 1
    tiny["engine"], tiny["env_seeding"] = "vectorized", "v2"
    exp_file = tmp_path / "exp.toml"
    exp_file.write_text(tomli_w.dumps(tiny))
    out = tmp_path / "tune"
    result = CliRunner().invoke(app, ["tune", str(exp_file), "--out", str(out), "--workers", "1"])
    assert result.exit_code == 0, result.output
    doc = tomllib.loads((out / "tuned.toml").read_text())
    assert (doc["engine"], doc["env_seeding"]) == ("vectorized", "v2") and "device" not in doc  # at its default
    assert {(t.engine, t.env_seeding) for t in load_experiment(str(out / "tuned.toml")).trials()} == {("vectorized",
                                                                                                        "v2")}
