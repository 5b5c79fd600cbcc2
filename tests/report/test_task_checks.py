"""The report's task checks (report/task_checks.py): the random-policy probe's line per
env, with the wall contacts on an env that counts them."""

from __future__ import annotations

from types import SimpleNamespace

from pgbaselines.report.task_checks import task_check_lines, task_checks_frame

_RATES = {"goal": 0.25, "trap": 0.0, "collision": 0.0, "timeout": 0.75, "return": 0.25}


def test_the_probe_line_gives_the_wall_contacts_only_where_the_env_counts_them() -> None:
    run = SimpleNamespace(envs=["Maze-v0", "Car-v0"])
    probes = [{"env": "Maze-v0", "episodes": 8, **_RATES, "wall_contact": 0.375, "wall_contact_steps": 12.5},
              {"env": "Car-v0", "episodes": 8, **_RATES}]
    lines = task_check_lines(run, probes, [])  # type: ignore[arg-type]  (only .envs is read)
    maze, car = "\n".join(lines["Maze-v0"]), "\n".join(lines["Car-v0"])
    assert "over 8 episodes: goal 0.250, trap 0.000, collision 0.000, timeout 0.750 (mean return 0.2)." in maze
    assert "0.375 of the episodes touched a wall on at least one step, 12.5 steps per episode" in maze
    assert "timeout 0.750 (mean return 0.2)." in car and "wall" not in car
    frame = task_checks_frame(probes, [])
    assert frame["wall_contact"].tolist()[0] == 0.375 and frame["wall_contact"].isna().tolist() == [False, True]


def test_a_probe_that_fails_is_a_line_of_its_env_not_a_crash(monkeypatch):
    from pgbaselines.report import task_checks

    run = SimpleNamespace(envs=["A-v0"], document={})
    monkeypatch.setattr("pgbaselines.run.config.experiment_from_document", lambda doc: None)
    monkeypatch.setattr("pgbaselines.run.probe.probe_trial", lambda exp, env, baseline: None)

    def fails(trial, episodes):
        raise ValueError("too many values to unpack (expected 2)")

    monkeypatch.setattr("pgbaselines.run.probe.random_policy_outcomes", fails)
    rows = task_checks.probe_rows(run, episodes=3)
    assert rows == [{"env": "A-v0", "episodes": 0, "error": "ValueError: too many values to unpack (expected 2)"}]
    lines = task_checks.task_check_lines(run, rows, [])["A-v0"]
    assert "Not measured: the env could not run the probe (ValueError: too many values to unpack" in "\n".join(lines)
