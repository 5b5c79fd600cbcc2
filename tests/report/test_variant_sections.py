"""The sweep section of the report (the tuned section is tested with the tuned round trip)."""

from __future__ import annotations

from rich.console import Console

from pgbaselines.report.build import write_report
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment

QUIET = Console(stderr=True, quiet=True)


def test_sweep_report_has_a_table_and_a_figure_per_key(tmp_path):
    doc = {"name": "sw", "envs": ["Pendulum-v1"], "baselines": ["vpi"], "seeds": [0, 1], "iterations": 1,
           "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1}, "eval": {"every_iterations": 0, "episodes": 1},
           "sweep": {"ppo.learning_rate": [1e-3, 3e-4, 1e-4], "ppo.clip_range": [0.1]}}
    run_experiment(experiment_from_document(doc), tmp_path / "run", workers=1, console=QUIET, command=["test"])
    text = write_report(tmp_path / "run", tmp_path / "report", reps=200, maps=False).read_text()
    section = text[text.index("## Sweep sensitivity"):]
    lr = section[section.index("### `ppo.learning_rate`"):section.index("### `ppo.clip_range`")]
    rows = [line for line in lr.splitlines() if line.startswith("| `Pendulum-v1`")]
    # sorted by the value the trials ran with; the base baseline is the point at its own setting
    assert [r.split(" | ")[2:4] for r in rows] == [
        ["0.0001", "`vpi-ppo.learning_rate-0.0001`"], ["0.0003 (own)", "`vpi`"],
        ["0.001", "`vpi-ppo.learning_rate-0.001`"]]
    assert all(" | 2/2 | " in r for r in rows)
    for key in ("ppo.learning_rate", "ppo.clip_range"):
        name = f"sweep_{key}.png"
        assert f"figures/{name}" in section and (tmp_path / "report" / "figures" / name).is_file()
    assert "## Default against tuned settings" not in text


def test_a_report_without_sweep_or_tuning_has_neither_section(tmp_path):
    doc = {"name": "plain", "envs": ["Pendulum-v1"], "baselines": ["vpi"], "seeds": [0], "iterations": 1,
           "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1}, "eval": {"every_iterations": 0, "episodes": 1}}
    run_experiment(experiment_from_document(doc), tmp_path / "run", workers=1, console=QUIET, command=["test"])
    text = write_report(tmp_path / "run", tmp_path / "report", reps=200, maps=False).read_text()
    assert "## Sweep" not in text and "## Default against tuned" not in text
    assert "`Pendulum-v1` has no TaskSpec: success, trap and collision count only the env's own" in text
    assert text.endswith("\n") and not text.endswith("\n\n")


def test_only_an_env_without_a_taskspec_gets_the_note_on_its_outcome_flags():
    from pgbaselines.report.markdown import env_lines

    assert any("has no TaskSpec" in line for line in env_lines("Pendulum-v1", [], []))
    assert not any("has no TaskSpec" in line for line in env_lines("pgbaselines/CarNav-v1", [], []))
