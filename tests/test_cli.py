"""The command line: listings, and one-line errors with exit code 2."""

from __future__ import annotations

import errno
import json
import os
import sys

import pytest
import typer
from typer.testing import CliRunner

from pgbaselines.cli import app

runner = CliRunner()


def test_list_json_names_envs_and_baselines_with_config_fields():
    result = runner.invoke(app, ["list", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert "pgbaselines/CarNav-v1" in data["envs"] and "pgbaselines/QuadTrap-v1" in data["envs"]
    assert "vpi" in data["baselines"] and data["baselines"]["vpi"]["summary"]
    # Baselines add per-env notes: the OC model-selection rule (paper §III-B), with each candidate's verdict.
    car, quad = (data["env_notes"][e]["OC model (paper §III-B selection)"]
                 for e in ("pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"))
    assert car.startswith("dubins3d") and quad.startswith("planar_quad6d")
    assert "bicycle4d: criterion 1" in car
    # Every config key comes with its meaning (the stein keys, the oc keys of its three sections, PPO-free envs).
    stein = {f["name"]: f["doc"] for f in data["baselines"]["stein"]["config"]}
    assert stein["phi_lr"] == "Adam learning rate of φ (paper)"
    oc = {f["name"]: f["doc"] for f in data["baselines"]["oc"]["config"]}
    assert all(oc.values()), [k for k, v in oc.items() if not v]
    assert all(f["doc"] for f in data["env_config"]["pgbaselines/CarNav-v1"])
    # and the experiment's own [ppo] and [eval] keys
    ppo = {f["name"]: f for f in data["trial_config"]["ppo"]}
    assert ppo["gamma"] == {"name": "gamma", "type": "float", "default": 0.998, "doc": "discount per env step"}
    assert all(f["doc"] for f in data["trial_config"]["eval"])
    # the experiment file's top-level keys (document-only ones too), [[claim]] and [[excluded_seeds]]
    top = {f["name"]: f for f in data["trial_config"]["experiment"]}
    assert top["iterations"]["default"] == 10 and top["bootstrap_reps"]["default"] == 50_000
    assert {"claim", "excluded_seeds", "sweep", "tune", "tuned", "cell"} <= set(top) and "raw" not in top
    assert all(f["doc"] for part in ("experiment", "claim", "excluded_seeds") for f in data["trial_config"][part])


def test_list_table():
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0 and "vpi" in result.output and "CarNav" in result.output


def _snapshot(root) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "no-such-experiment"], "neither a packaged experiment"),
        (["run", "quick", "--set", "ppo.n_step=3"], "unknown key 'ppo.n_step'"),
        (["run", "quick", "--baselines", "vpi,nope"], "--baselines: 'nope' is not in experiment 'quick'"),
        (["run", "quick", "--envs", "Nope-v0"], "--envs: 'Nope-v0' is not in experiment 'quick'"),
        (["run", "quick", "--seeds", "1,2,1"], "--seeds: 1 is given twice; name each once"),
        (["run", "quick", "--baselines", "vpi,oc,vpi"], "--baselines: 'vpi' is given twice; name each once"),
        (["run", "quick", "--set", "baselines=['nope']"], "unknown baseline 'nope'"),
        (["run", "quick", "--set", "envs=['Nope-v0']"], "unknown env id 'Nope-v0'"),
        (["run", "quick", "--seeds", "a,b"], "--seeds must be comma-separated integers"),
        (["run", "quick", "--backend", "slurm"], "unknown backend 'slurm'"),
        (["report", "/no/such/run"], "is not a run folder"),
        (["show-env", "Nope-v0"], "unknown env id 'Nope-v0'"),
        (["run", "quick", "--workers", "0"], "--workers must be >= 1"),
        (["run", "quick", "--max-cell-seeds", "0"], "--max-cell-seeds must be >= 1"),
        (["run", "quick", "--seeds", ","], "--seeds"),
        (["run", "quick", "--envs", ","], "--envs: ',' names nothing"),
        (["run", "quick", "--set", "ppo.clip_range=-0.2"], "ppo.clip_range must be > 0"),
        (["run", "quick", "--set", "ppo.target_kl=-1"], "ppo.target_kl must be > 0"),
        (["run", "quick", "--set", "ppo.net_arch=[0]"], "ppo.net_arch must be a non-empty list"),
        (["run", "quick", "--set", "ppo.learning_rate=nan"], "expected a finite number"),
        (["run", "quick", "--set", "ppo.learning_rate=-1e-3"], "ppo.learning_rate must be > 0"),
        (["run", "quick", "--set", "ppo.log_std_init=inf"], "expected a finite number"),
        (["run", "quick", "--set", "eval.every_iterations=-1"], "eval.every_iterations must be >= 0"),
        (["run", "quick", "--set", "eval.episodes=0"], "eval.episodes must lie in [1, 100,000], got 0"),
        (["run", "quick", "--set", "seeds=[4294967296]"], "seeds must be a non-empty list of integers"),
        (["run", "quick", "--set", "iterations=true"], "iterations"),
        (["run", "quick", "--set", "baseline.vpi=3"], "must be a table of keys"),
        (["run", "quick", "--set", "baselines=[['vpi']]"], "baselines must be a non-empty list of strings"),
        (["run", "quick", "--set", "baselines=['vpi','vpi']"], "'vpi' is listed twice"),
        (["run", "quick", "--set", "baselines=['../x']", "--set", "baseline.'../x'.use='vpi'"], "not a valid name"),
        (["run", "quick", "--set", "name='/abs/where'"], "name: '/abs/where' is not a valid name"),
        (["run", "quick", "--set", "env.'pgbaselines/CarNav-v1'.nope=1"], "unknown key"),
        (["run", "quick", "--set", "baseline.oc.require_acceptance=3"], "expected true or false"),
        (["show-env", "pgbaselines/CarNav-v1", "--random-episodes", "0"], "must lie in [1, 100000], got 0"),
        (["calibrate", "no-such-plan"], "neither packaged"),
        (["show-env", "CartPole-v1"], "has no TaskSpec (RL info) to draw"),
        (["run", "quick", "--set", "envs=['CartPole-v1']", "--set", "baselines=['stein']"],
         "needs a continuous (Box) action space"),
        (["run", "quick", "--set", "envs=['CartPole-v1']", "--set", "baselines=['oc']"], "needs the env's TaskSpec"),
        # click's usage errors, one line each with the valid choices
        (["run", "quick", "--nope"], "valid options of 'root run': --address, --backend, --baselines"),
        (["list", "--jsn"], "valid options of 'root list': --json, --help"),
        (["nope"], "No such command 'nope'; valid commands of 'root': list, run, report"),
        (["perf", "nope"], "valid commands of 'root perf': envs, harness"),
        (["perf", "engine-cost", "--seeds", "0"], "--seeds must be an integer in [1, 1000], got 0"),
        (["perf", "engine-cost", "--iterations", "0"], "--iterations must be >= 1, got 0"),
        (["perf", "engine-cost", "--baselines", "nope"], "--baselines: nope not registered; valid: "),
        (["perf", "engine-cost", "--envs", ","], "--envs: ',' names nothing"),
        (["perf", "engine-cost", "--envs", "pgbaselines/CarNav-v1,"], "--envs: 'pgbaselines/CarNav-v1,' has an empty"),
        (["perf", "engine", "--baselines", "vpi,,oc"], "--baselines: 'vpi,,oc' has an empty item (item 2)"),
        (["run", "quick", "--seeds", "1,,2"], "--seeds: '1,,2' has an empty item (item 2)"),
        (["run", "quick", "--baselines", "vpi,"], "--baselines: 'vpi,' has an empty item (item 2)"),
        (["calibrate", "paper-tasks", "--only", ",car-v1"], "--only: ',car-v1' has an empty item (item 1)"),
        (["oc-value", "pgbaselines/CarNav-v1", "--set", "slice=theta=abc"], "slice: theta='abc' is not a finite"),
        (["oc-value", "pgbaselines/CarNav-v1", "--set", "slice=theta=nan"], "slice: theta='nan' is not a finite"),
        (["oc-value", "pgbaselines/CarNav-v1", "--set", "slice=theta=1,theta=2"], "slice: 'theta' is given twice"),
        (["oc-value", "pgbaselines/CarNav-v1", "--set", "slice==1"], "slice: '=1' is not name=value"),
        (["oc-value", "pgbaselines/CarNav-v1", "--set", "slice={theta='x'}"], "slice: theta='x' is not a finite"),
        (["show-env"], "Missing argument"),
        (["run", "quick", "--workers", "two"], "Invalid value for '--workers'"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(args, message, tmp_path):
    if args[0] == "run":
        args = [*args, "--out", str(tmp_path / "run")]
    (tmp_path / "bystander.txt").write_text("must survive")
    before = _snapshot(tmp_path)
    result = runner.invoke(app, args)
    assert _snapshot(tmp_path) == before  # nothing written or removed anywhere
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr
    assert not (tmp_path / "run").exists()  # nothing half-written


def test_paths_that_cannot_be_folders_are_one_line_errors(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00\x01")
    damaged_run = tmp_path / "damaged_run"
    damaged_run.mkdir()
    (damaged_run / "experiment.toml").write_bytes(b"\xff\xfe")
    folder_toml = tmp_path / "folder_toml"
    (folder_toml / "experiment.toml").mkdir(parents=True)
    for args, message in [
        (["run", "quick", "--out", str(a_file)], "a file is where a folder is needed"),
        (["run", "quick", "--out", str(a_file / "under")], "a part of the path is a file"),
        (["run", str(binary), "--out", str(tmp_path / "r")], "invalid TOML"),
        (["report", str(a_file)], "is not a run folder"),
        (["report", str(damaged_run)], "experiment.toml is damaged"),
        (["report", str(folder_toml)], "is not a run folder (experiment.toml is not a file)"),
    ]:
        result = runner.invoke(app, args)
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], (args, result.stderr)
    assert a_file.read_text() == "x"


@pytest.mark.parametrize(("code", "words"), [
    (errno.EROFS, "cannot write ro/out: Read-only file system (a read-only file system; give a folder you can"),
    (errno.ENOSPC, "cannot write ro/out: No space left on device (the disk is full"),
    (errno.EBUSY, "cannot write ro/out: Device or resource busy (a mount point"),
])
def test_the_machine_refusing_a_write_is_one_line_and_exit_code_2(code, words, capsys):
    """A read-only file system, a full disk or a mount point raise plain OSErrors; each command
    ends with one line naming the path, not a traceback."""
    from pgbaselines.cli_common import user_errors

    def writes() -> None:
        raise OSError(code, os.strerror(code), "ro/out")

    with pytest.raises(typer.Exit) as info:
        user_errors(writes)()
    err = capsys.readouterr().err
    assert info.value.exit_code == 2 and err.count("\n") == 1 and err.startswith(f"error: {words}"), err


def test_folder_targets_are_checked_before_the_work(tmp_path):
    from pgbaselines.core.atomic_io import check_folder_target

    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    check_folder_target(tmp_path / "new" / "deeper")  # missing parents are fine, and nothing is made
    assert not (tmp_path / "new").exists()
    for path, words in [(a_file, "is a file; give a folder path"), (a_file / "under", "is a file, not a folder")]:
        with pytest.raises(ValueError, match=words):
            check_folder_target(path)
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    if os.access(locked, os.W_OK):  # root writes anywhere: the permission case cannot be seen here
        return
    with pytest.raises(ValueError, match="is not writable"):
        check_folder_target(locked / "out")


def test_start_up_imports_no_heavy_stack():
    """``pgbaselines --help`` and every user error pay only for the command line: torch, SB3, the
    report's plotting and statistics stack and optuna load inside the commands that use them (a
    fresh interpreter: this one has them loaded already)."""
    import subprocess

    heavy = ("torch", "stable_baselines3", "matplotlib", "pandas", "scipy", "rliable", "optuna", "casadi")
    code = f"import sys, pgbaselines.cli; print([m for m in {heavy!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out
