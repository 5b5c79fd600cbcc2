"""`pgbaselines tune` bad input: one line, exit code 2, nothing written."""

from __future__ import annotations

import pytest
import tomli_w
from typer.testing import CliRunner

from pgbaselines.cli import app


def _snapshot(root) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _space(tiny, **ppo):
    tiny["tune"]["space"]["ppo"] = ppo
    return tiny


@pytest.mark.parametrize(("change", "flags", "message"), [
    (lambda t: _space(t, learnig_rate={"low": 1e-4, "high": 1e-3}), [], "unknown key 'tune.space.ppo.learnig_rate'"),
    (lambda t: _space(t, learning_rate={"low": 1e-3, "high": 1e-4}), [], "empty range"),
    (lambda t: {**t, "baseline": {"stein": {"phi_steps": 2, "ppo": {"n_steps": 128}}}}, [],
     "budget differs between baselines on Pendulum-v1"),
    (lambda t: t, ["--storage", "sqlite:////no/such/folder/x.db"], "--storage 'sqlite:////no/such/folder/x.db' "
                                                                   "cannot be opened"),
    (lambda t: t, ["--storage", "nope://x"], "cannot be opened"),
    (lambda t: t, ["--trials", "0"], "--trials must be an integer in [1, 100,000]"),
    (lambda t: t, ["--workers", "0"], "--workers must be >= 1"),
    (lambda t: t, ["--set", "tune.seeds=[0]"], "tune.seeds: 0 is also an evaluation seed"),
    (lambda t: {k: v for k, v in t.items() if k != "tune"}, [], "has no [tune] table"),
    (lambda t: t, ["--stop-after", "later"], "--stop-after must be a duration such as 90m"),
])
def test_bad_tuning_input_is_one_line_and_exit_code_2(tmp_path, tiny, change, flags, message):
    exp_file = tmp_path / "exp.toml"
    exp_file.write_text(tomli_w.dumps(change(tiny)))
    before = _snapshot(tmp_path)
    result = CliRunner().invoke(app, ["tune", str(exp_file), "--out", str(tmp_path / "out"), *flags])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr
    assert _snapshot(tmp_path) == before and not (tmp_path / "out").exists()


def test_a_folder_holding_another_tuning_is_refused(tmp_path, tiny):
    exp_file = tmp_path / "exp.toml"
    exp_file.write_text(tomli_w.dumps(tiny))
    out = tmp_path / "out"
    out.mkdir()
    (out / "experiment.toml").write_text('name = "other"\n')
    (out / "studies.db").write_bytes(b"")  # a tuning folder has its study database
    result = CliRunner().invoke(app, ["tune", str(exp_file), "--out", str(out)])
    assert result.exit_code == 2 and "holds the tuning of a different experiment" in result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["experiment.toml", "studies.db"]
    assert (out / "studies.db").read_bytes() == b""


def test_stop_after_runs_a_first_trial_says_what_is_left_and_a_rerun_finishes(tmp_path, tiny):
    exp_file = tmp_path / "exp.toml"
    exp_file.write_text(tomli_w.dumps(tiny))
    args = ["tune", str(exp_file), "--out", str(tmp_path / "out"), "--workers", "1"]
    result = CliRunner().invoke(app, [*args, "--stop-after", "0.000001s"])
    assert result.exit_code == 3 and "stopped: --stop-after 0.000001s had passed" in result.stderr, result.stderr
    assert "Pendulum-v1/vpi: 1/3 trials" in result.stderr and not (tmp_path / "out" / "tuned.toml").exists()
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0 and (tmp_path / "out" / "tuned.toml").is_file(), result.stderr
