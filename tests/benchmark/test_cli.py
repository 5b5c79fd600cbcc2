"""The command line: listings, and one-line errors with exit code 2."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from pgbaselines.cli import app

runner = CliRunner()


def test_list_json_names_envs_and_baselines_with_config_fields():
    result = runner.invoke(app, ["list", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert "pgbaselines/CarNav-v1" in data["envs"] and "pgbaselines/QuadTrap-v1" in data["envs"]
    assert "vpi" in data["baselines"] and data["baselines"]["vpi"]["summary"]
    # The OC model-selection rule (paper §III-B) is shown per env, with each candidate's verdict.
    assert data["oc_models"]["pgbaselines/CarNav-v1"]["chosen"].startswith("dubins3d")
    assert data["oc_models"]["pgbaselines/QuadTrap-v1"]["chosen"].startswith("planar_quad6d")
    verdicts = {c["model"]: c["verdict"] for c in data["oc_models"]["pgbaselines/CarNav-v1"]["candidates"]}
    assert verdicts["bicycle4d"].startswith("criterion 1")


def test_list_table():
    result = runner.invoke(app, ["list"])
    assert result.exit_code == 0 and "vpi" in result.output and "CarNav" in result.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "no-such-experiment"], "neither a packaged experiment"),
        (["run", "quick", "--set", "ppo.n_step=3"], "unknown key 'ppo.n_step'"),
        (["run", "quick", "--baselines", "vpi,nope"], "--baselines: 'nope' is not in experiment 'quick'"),
        (["run", "quick", "--envs", "Nope-v0"], "--envs: 'Nope-v0' is not in experiment 'quick'"),
        (["run", "quick", "--set", "baselines=['nope']"], "unknown baseline 'nope'"),
        (["run", "quick", "--set", "envs=['Nope-v0']"], "unknown env 'Nope-v0'"),
        (["run", "quick", "--seeds", "a,b"], "--seeds must be comma-separated integers"),
        (["run", "quick", "--backend", "slurm"], "unknown backend 'slurm'"),
        (["report", "/no/such/run"], "is not a run folder"),
        (["show-env", "Nope-v0"], "unknown env 'Nope-v0'"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(args, message, tmp_path):
    if args[0] == "run":
        args = [*args, "--out", str(tmp_path / "run")]
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr
    assert not (tmp_path / "run").exists()  # nothing half-written
