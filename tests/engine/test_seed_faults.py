"""One seed's fault costs that seed alone, on both engines: a plug-in baseline that faults one
chosen seed at its second iteration (its hook raises, or it returns NaN advantages), and the
batched Stein group made to fail for one seed. The other seeds' trial folders are complete and
bit for bit those of a run without the faulty seed; the faulty seed's error.txt names it; the
command's exit code says a trial failed; a rerun trains only that seed."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from rich.console import Console
from typer.testing import CliRunner

from pgbaselines.baselines import Baseline
from pgbaselines.baselines import registry as registry_module
from pgbaselines.core.config_tools import doc_field
from pgbaselines.run.config import TrialConfig, experiment_from_document
from pgbaselines.run.runner import run_experiment
from pgbaselines.run.trial import WALL_TIME_COLUMNS, load_trial_model

QUIET = Console(stderr=True, quiet=True)
FAULTY_SEED = 1


@dataclass(frozen=True)
class FaultConfig:
    mode: str = doc_field("raise", "what the faulty seed does at its fault iteration: raise or nan")
    seed: int = doc_field(FAULTY_SEED, "the seed that faults")
    iteration: int = doc_field(2, "the iteration (1-based) at which it faults")


class FaultOneSeed(Baseline):
    """The critic's advantage, except for one seed at one iteration."""

    summary = "test plug-in: one seed faults mid-training"
    Config = FaultConfig

    def build(self, ctx: Any) -> None:
        self.calls = 0

    def advantages(self, rollout: Any) -> np.ndarray:
        self.calls += 1
        if self.ctx.seed == self.config.seed and self.calls == self.config.iteration:
            if self.config.mode == "raise":
                raise RuntimeError("injected fault")
            return np.full_like(rollout.critic_advantages, np.nan)
        return rollout.critic_advantages


class FaultInLoss(FaultOneSeed):
    """Its own actor loss (so the engine calls it seed by seed, per minibatch): the faulty seed's
    raises, or is NaN, in its fault iteration."""

    def advantages(self, rollout: Any) -> np.ndarray:
        self.calls += 1
        return rollout.critic_advantages

    def policy_loss(self, mb: Any) -> th.Tensor:
        if self.ctx.seed == self.config.seed and self.calls == self.config.iteration:
            if self.config.mode == "raise":
                raise RuntimeError("injected fault")
            if self.config.mode == "nan_grad":  # a finite loss (+ √0) whose gradient is NaN (0 · ∞)
                return mb.clipped_surrogate + th.sqrt((mb.log_prob - mb.log_prob.detach()).abs()).sum()
            return mb.clipped_surrogate * float("nan")
        return mb.clipped_surrogate


@pytest.fixture
def plugin(monkeypatch: pytest.MonkeyPatch) -> None:
    registry_module.available_baselines()
    monkeypatch.setattr(registry_module, "_REGISTRY", dict(registry_module._REGISTRY))
    registry_module.register_baseline("faulty")(FaultOneSeed)
    registry_module.register_baseline("faulty-loss")(FaultInLoss)


def _doc(engine: str, baseline: str, seeds: list[int], mode: str = "raise") -> dict[str, Any]:
    doc = {"name": "faults", "engine": engine, "envs": ["pgbaselines/CarNav-v1"], "baselines": [baseline],
           "seeds": seeds, "iterations": 3, "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 2},
           "eval": {"every_iterations": 1, "episodes": 2}}
    if baseline.startswith("faulty"):
        doc["baseline"] = {baseline: {"mode": mode}}
    return doc


def _folder(out: Path, baseline: str, seed: int) -> Path:
    return out / "CarNav-v1" / baseline / f"seed-{seed}"


def _numbers(folder: Path) -> dict[str, Any]:
    """Everything a trial records that a rerun must reproduce: CSV numbers (no wall times), the
    result without its timing, the saved policy's weights."""
    out: dict[str, Any] = {}
    for name in ("progress.csv", "eval.csv"):
        with (folder / name).open() as fh:
            out[name] = [{k: v for k, v in row.items() if k not in WALL_TIME_COLUMNS} for row in csv.DictReader(fh)]
    result = json.loads((folder / "result.json").read_text())
    out["result"] = {k: v for k, v in result.items() if k not in ("wall_seconds", "cell_wall_seconds", "cell_seeds")}
    trial = TrialConfig.from_dict(json.loads((folder / "config.json").read_text())["trial"])
    from pgbaselines.envs import make_vec

    model = load_trial_model(trial, folder / "model.zip", make_vec(trial.env_id, 1, seed=0))
    out["weights"] = {k: v.clone() for k, v in model.policy.state_dict().items()}
    return out


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    weights = a["weights"].keys() == b["weights"].keys() and all(
        th.equal(a["weights"][k], b["weights"][k]) for k in a["weights"])
    return weights and all(a[k] == b[k] for k in ("progress.csv", "eval.csv", "result"))


def _check_fault_costs_one_seed(tmp_path: Path, engine: str, baseline: str, mode: str, reason: str) -> None:
    out = tmp_path / "run"
    summary = run_experiment(experiment_from_document(_doc(engine, baseline, [0, FAULTY_SEED, 2], mode)), out,
                             workers=1, console=QUIET)
    assert sorted(r["seed"] for r in summary.completed) == [0, 2]
    assert [Path(f).name for f, _ in summary.failed] == [f"seed-{FAULTY_SEED}"]
    assert summary.failed[0][1].startswith(f"seed {FAULTY_SEED} of CarNav-v1/{baseline} failed after 1 iteration")
    error = (_folder(out, baseline, FAULTY_SEED) / "error.txt").read_text()
    assert error.startswith(f"seed {FAULTY_SEED} of CarNav-v1/{baseline} failed after 1 iteration: ")
    assert reason in error.splitlines()[0]
    assert not (_folder(out, baseline, FAULTY_SEED) / "result.json").exists()
    alone = tmp_path / "without"
    clean = run_experiment(experiment_from_document(_doc(engine, baseline, [0, 2], mode)), alone, workers=1,
                           console=QUIET)
    assert clean.failed == []
    for seed in (0, 2):
        assert _same(_numbers(_folder(out, baseline, seed)), _numbers(_folder(alone, baseline, seed))), seed
    again = run_experiment(experiment_from_document(_doc(engine, baseline, [0, FAULTY_SEED, 2], mode)), out,
                           workers=1, console=QUIET)
    assert again.skipped == 2 and [Path(f).name for f, _ in again.failed] == [f"seed-{FAULTY_SEED}"]


@pytest.mark.parametrize("engine", ["vectorized", "sb3"])
@pytest.mark.parametrize(("mode", "reason"), [("raise", "RuntimeError: injected fault"),
                                              ("nan", "non-finite advantage")])
def test_a_plugins_fault_in_one_seed_costs_that_seed(plugin: None, tmp_path: Path, engine: str, mode: str,
                                                     reason: str) -> None:
    _check_fault_costs_one_seed(tmp_path, engine, "faulty", mode, reason)


@pytest.mark.parametrize(("engine", "mode", "reason"), [
    ("vectorized", "raise", "policy_loss raised RuntimeError: injected fault"),
    ("sb3", "raise", "RuntimeError: injected fault"),
    ("vectorized", "nan", "non-finite loss in epoch 1"),
    ("vectorized", "nan_grad", "non-finite gradient norm in epoch 1"),
])
def test_a_fault_in_one_seeds_own_loss_costs_that_seed(plugin: None, tmp_path: Path, engine: str, mode: str,
                                                       reason: str) -> None:
    _check_fault_costs_one_seed(tmp_path, engine, "faulty-loss", mode, reason)


@pytest.fixture
def faulty_stein_group(monkeypatch: pytest.MonkeyPatch, request: pytest.FixtureRequest) -> str:
    """The batched Stein group faults at its second ``fit_before_update`` when the faulty seed is
    among its seeds: it raises (naming no seed), or hands back NaN advantages in that seed's row."""
    from pgbaselines.baselines.stein import SteinGroup

    mode = request.param
    original = SteinGroup.fit_before_update

    def fit_before_update(self: SteinGroup, rollouts: Any) -> Any:
        self.calls = getattr(self, "calls", 0) + 1
        out = original(self, rollouts)
        seeds = [b.ctx.seed for b in self.baselines]
        if self.calls == 2 and FAULTY_SEED in seeds:
            if mode == "raise":
                raise RuntimeError("injected group fault")
            self._advantages[seeds.index(FAULTY_SEED)][:] = np.nan
        return out

    monkeypatch.setattr(SteinGroup, "fit_before_update", fit_before_update)
    return mode


@pytest.mark.parametrize("faulty_stein_group", ["raise", "nan"], indirect=True)
def test_a_fault_inside_a_batched_group_costs_one_seed(faulty_stein_group: str, tmp_path: Path) -> None:
    reason = "injected group fault" if faulty_stein_group == "raise" else "non-finite advantage"
    _check_fault_costs_one_seed(tmp_path, "vectorized", "stein", faulty_stein_group, reason)


def test_the_exit_code_says_a_trial_failed(plugin: None, tmp_path: Path) -> None:
    from pgbaselines.cli import app

    exp = tmp_path / "faults.toml"
    exp.write_text("\n".join([
        'name = "faults"', 'engine = "vectorized"', 'envs = ["pgbaselines/CarNav-v1"]', 'baselines = ["faulty"]',
        "seeds = [0, 1]", "iterations = 2", "[ppo]", "n_steps = 64", "batch_size = 32", "n_epochs = 1",
        "[eval]", "every_iterations = 0", "episodes = 2"]) + "\n")
    result = CliRunner().invoke(app, ["run", str(exp), "--out", str(tmp_path / "run"), "--workers", "1",
                                      "--no-report"])
    assert result.exit_code == 1, result.output
    assert "1 trial(s) run, 0 already complete, 1 failed" in result.output
    assert f"seed {FAULTY_SEED} of CarNav-v1/faulty failed" in result.output
