"""A baseline nobody here wrote reaches every part of the suite through the ``Baseline`` hooks
alone: its own diagnostics and figure in the report, its per-env notes in ``pgbaselines list``,
its variants in the estimator check, and a command of its package on the command line."""

from __future__ import annotations

import importlib.metadata
import io
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

from pgbaselines.baselines import Baseline
from pgbaselines.baselines import registry as registry_module
from pgbaselines.baselines.estimators import EstimatorCase
from pgbaselines.baselines.figures import BaselineFigure
from pgbaselines.core.config_tools import doc_field


@dataclass(frozen=True)
class ShrinkConfig:
    factor: float = doc_field(0.5, "share of the critic's advantage that is kept")


class ShrinkAdvantage(Baseline):
    summary = "test plug-in: shrinks the critic's advantage"
    Config = ShrinkConfig
    diagnostics: ClassVar[dict[str, str]] = {"kept_std": "kept A std"}

    def advantages(self, rollout: Any) -> np.ndarray:
        self._kept = rollout.critic_advantages * self.config.factor
        return self._kept

    def fit_after_update(self, rollout: Any) -> dict[str, float]:
        return {"kept_std": float(np.std(self._kept))}

    @classmethod
    def env_notes(cls, task_spec: Any) -> dict[str, str]:
        return {"shrink note": f"{0 if task_spec is None else task_spec.n_rays} rays"}

    @classmethod
    def report_figures(cls, request: Any) -> list[BaselineFigure]:
        (request.out_dir / f"shrink_{request.file_slug}.png").write_bytes(b"\x89PNG not really")
        return [BaselineFigure("shrink", "Shrink factor", f"shrink_{request.file_slug}.png",
                               caption=f"factor {request.config.factor} of {len(request.trial_infos)} trial(s)")]

    @classmethod
    def estimator_cases(cls, setting: Any) -> list[EstimatorCase]:
        return [EstimatorCase("shrink half", ShrinkConfig(0.5), False, "halves the advantage")]


@pytest.fixture
def plugin(monkeypatch: pytest.MonkeyPatch) -> type[Baseline]:
    registry_module.available_baselines()  # the built-ins registered first, into the real registry
    monkeypatch.setattr(registry_module, "_REGISTRY", dict(registry_module._REGISTRY))  # the plug-in only here
    return registry_module.register_baseline("shrink")(ShrinkAdvantage)


def test_report_shows_a_plugins_own_diagnostics_and_figure(plugin: type[Baseline], tmp_path: Path):
    from pgbaselines.report.build import write_report
    from pgbaselines.run.config import experiment_from_document
    from pgbaselines.run.runner import run_experiment

    doc = {"name": "plug", "envs": ["pgbaselines/CarNav-v1"], "baselines": ["vpi", "shrink"], "seeds": [0],
           "iterations": 2, "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
           "eval": {"every_iterations": 1, "episodes": 2}, "baseline": {"shrink": {"factor": 0.25}}}
    folder = tmp_path / "run"
    summary = run_experiment(experiment_from_document(doc), folder, workers=1, command=["test"],
                             console=Console(file=io.StringIO()))
    assert not summary.failed, summary.failed
    text = write_report(folder, reps=50).read_text()
    assert "Own diagnostics of **shrink**:" in text and "| kept A std |" in text
    assert "](figures/shrink_CarNav-v1.png)" in text and "factor 0.25 of 1 trial(s)" in text
    import pandas as pd

    diagnostics = pd.read_csv(folder / "report" / "diagnostics.csv").set_index("baseline")
    assert diagnostics.loc["shrink", "kept_std"].notna().all() and diagnostics.loc["vpi", "kept_std"].isna().all()


def test_list_and_estimator_check_ask_the_plugin(plugin: type[Baseline]):
    from pgbaselines.cli import app
    from pgbaselines.tools.estimator_check import case_names, run_estimator_check

    data = json.loads(CliRunner().invoke(app, ["list", "--json"]).output)
    assert data["env_notes"]["pgbaselines/CarNav-v1"]["shrink note"] == "8 rays"
    assert {f["name"]: f["doc"] for f in data["baselines"]["shrink"]["config"]} == {
        "factor": "share of the critic's advantage that is kept"}
    assert case_names()["shrink half"] is False
    rows, _ = run_estimator_check(batches=40, batch_size=16, problems=["smooth"], estimators=["shrink half"],
                                  fit_samples=64, fit_steps=0, batch_steps=0, biased_batches=40)
    by_name = {r["estimator"]: r for r in rows}
    # A halved advantage halves the gradient: biased by half of ∇J, which the check sees (through
    # its hooks; it has no batched form, so one row).
    assert [r["form"] for r in rows if r["estimator"] == "shrink half"] == ["per-seed"]
    assert by_name["shrink half"]["shows_bias"] and by_name["shrink half"]["bias_pct"] > 30


def test_a_plugin_whose_hook_fails_does_not_take_list_down(plugin: type[Baseline], monkeypatch: pytest.MonkeyPatch):
    from pgbaselines.cli import app

    def broken(cls: type, task_spec: Any) -> dict[str, str]:
        raise RuntimeError("no notes today")

    monkeypatch.setattr(plugin, "env_notes", classmethod(broken))
    result = CliRunner().invoke(app, ["list", "--json"])
    assert result.exit_code == 0, result.output
    notes = json.loads(result.output)["env_notes"]["pgbaselines/CarNav-v1"]
    assert notes["shrink note"] == "error: RuntimeError: no notes today"
    assert notes["OC model (paper §III-B selection)"].startswith("dubins3d")  # the other baselines' notes stay


def test_a_package_adds_a_command_through_the_entry_point_group(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import typer

    from pgbaselines import cli

    module = tmp_path / "ext_commands_pkg.py"
    module.write_text(
        "from pgbaselines.core.config_tools import ConfigError\n"
        "def hello(name: str) -> None:\n"
        "    if name == 'bad':\n"
        "        raise ConfigError('name: bad is not allowed; any other name is')\n"
        "    print(f'hello {name}')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    entry = importlib.metadata.EntryPoint(name="hello", value="ext_commands_pkg:hello", group=cli.COMMAND_GROUP)
    broken = importlib.metadata.EntryPoint(name="broken", value="no_such_pkg_xyz:run", group=cli.COMMAND_GROUP)
    monkeypatch.setattr(cli, "entry_points", lambda group: [entry, broken] if group == cli.COMMAND_GROUP else [])
    app = typer.Typer()
    monkeypatch.setattr(cli, "app", app)
    app.command("list")(lambda: None)
    cli.add_plugin_commands()  # the broken one is skipped with a warning, the others work
    runner = CliRunner()
    assert runner.invoke(app, ["hello", "world"]).output == "hello world\n"
    bad = runner.invoke(app, ["hello", "bad"])
    assert bad.exit_code == 2 and "error: name: bad is not allowed" in bad.output


def test_a_prepare_that_refuses_leaves_the_run_folder_as_it_was(plugin: type[Baseline], tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch):
    """``prepare`` runs before the folder is written (a V_oc that fails its acceptance check is
    refused this way): a new folder is not created, a run folder keeps its files byte for byte,
    and the fixed rerun into it resumes instead of being refused as "a different experiment"."""
    from pgbaselines.core.config_tools import ConfigError
    from pgbaselines.run.config import experiment_from_document
    from pgbaselines.run.runner import run_experiment

    refusing = {"on": True}

    def prepare(cls: type, config: Any, task_spec: Any, workers: int) -> dict[str, Any]:
        if refusing["on"]:
            raise ConfigError("shrink: refused by prepare")
        return {}

    doc = {"name": "plug", "envs": ["pgbaselines/CarNav-v1"], "baselines": ["shrink"], "seeds": [0],
           "iterations": 1, "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
           "eval": {"every_iterations": 1, "episodes": 1}}
    quiet = Console(file=io.StringIO())
    monkeypatch.setattr(plugin, "prepare", classmethod(prepare))

    def run(folder: Path, seeds: list[int]) -> Any:
        return run_experiment(experiment_from_document({**doc, "seeds": seeds}), folder, workers=1,
                              command=["test"], console=quiet)

    fresh = tmp_path / "new"
    with pytest.raises(ConfigError, match="refused by prepare"):
        run(fresh, [0])
    assert not fresh.exists()

    folder = tmp_path / "run"
    refusing["on"] = False
    assert len(run(folder, [0, 1]).completed) == 2
    shutil.rmtree(next(folder.rglob("seed-1")))  # one trial to redo: prepare runs again
    before = {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    refusing["on"] = True
    with pytest.raises(ConfigError, match="refused by prepare"):
        run(folder, [0, 1])
    assert {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before
    refusing["on"] = False
    resumed = run(folder, [0, 1])
    assert (resumed.skipped, len(resumed.completed), resumed.failed) == (1, 1, [])
