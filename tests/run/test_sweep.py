"""[sweep] expansion into named variants, and the per-baseline / per-cell settings they use."""

from __future__ import annotations

import pytest
import tomli_w
from rich.console import Console

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment
from pgbaselines.run.sweep import sweep_points, without_sweep

QUIET = Console(stderr=True, quiet=True)
DOC = {
    "name": "sw",
    "envs": ["Pendulum-v1"],
    "baselines": ["vpi", "stein"],
    "seeds": [0],
    "iterations": 1,
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    "baseline": {"stein": {"phi_steps": 2}},
    "eval": {"every_iterations": 0, "episodes": 1},
}


def _cells(exp):
    return {t.baseline: t for t in exp.trials()}


def test_sweep_expands_one_key_at_a_time_after_the_base_without_duplicating_it():
    exp = experiment_from_document({**DOC, "sweep": {"ppo.learning_rate": [1e-4, 3e-4],
                                                     "baseline.stein.phi_lr": [5e-4, 1e-3, 1e-2]}})
    # 3e-4 is PPO's own learning rate and 5e-4 stein's own φ rate: those points are the bases
    assert exp.baselines == ("vpi", "vpi-ppo.learning_rate-0.0001", "stein", "stein-ppo.learning_rate-0.0001",
                             "stein-phi_lr-0.001", "stein-phi_lr-0.01")
    cells = _cells(exp)
    assert cells["vpi-ppo.learning_rate-0.0001"].ppo.learning_rate == 1e-4
    assert cells["vpi-ppo.learning_rate-0.0001"].baseline_class == "vpi"
    assert cells["vpi"].ppo.learning_rate == 3e-4  # the variant's PPO keys are its own
    lr = cells["stein-ppo.learning_rate-0.0001"]
    assert (lr.ppo.learning_rate, lr.baseline_config.phi_lr, lr.baseline_config.phi_steps) == (1e-4, 5e-4, 2)
    phi = cells["stein-phi_lr-0.01"]
    assert (phi.ppo.learning_rate, phi.baseline_config.phi_lr, phi.baseline_class) == (3e-4, 1e-2, "stein")
    assert len({t.digest() for t in exp.trials()}) == len(exp.baselines)
    points = sweep_points(exp.raw, experiment_from_document(without_sweep(exp.raw)))
    assert [(p.key, p.base, p.name) for p in points if p.base == "stein" and p.key.startswith("baseline")] == [
        ("baseline.stein.phi_lr", "stein", "stein"), ("baseline.stein.phi_lr", "stein", "stein-phi_lr-0.001"),
        ("baseline.stein.phi_lr", "stein", "stein-phi_lr-0.01")]


def test_the_run_folder_keeps_the_sweep_as_written_and_re_expands_it_identically():
    exp = experiment_from_document({**DOC, "sweep": {"baseline.stein.phi_lr": [1e-3]}})
    assert exp.raw["baselines"] == ["vpi", "stein"] and exp.raw["sweep"] == {"baseline.stein.phi_lr": [1e-3]}
    again = experiment_from_document(exp.raw)
    assert [t.digest() for t in again.trials()] == [t.digest() for t in exp.trials()]
    assert tomli_w.dumps(dict(again.raw)) == tomli_w.dumps(dict(exp.raw))  # the resume check compares this text


def test_an_alias_base_keeps_its_target_and_keys():
    doc = {**DOC, "baselines": ["st2"], "baseline": {"st2": {"use": "stein", "phi_steps": 3}},
           "sweep": {"baseline.st2.unbiased": [True]}}
    exp = experiment_from_document(doc)
    variant = _cells(exp)["st2-unbiased-true"]
    assert variant.baseline_class == "stein" and variant.baseline_config.phi_steps == 3
    assert variant.baseline_config.unbiased is True


@pytest.mark.parametrize(("sweep", "message"), [
    ({"ppo.learnin_rate": [1e-4]}, "sweep: unknown key 'ppo.learnin_rate'; PPO keys: n_steps"),
    ({"baseline.stein.phi_lrr": [1e-4]}, "unknown key 'baseline.stein.phi_lrr'; keys of 'stein': objective"),
    ({"baseline.oc.gae_lambda": [1.0]}, "names baseline 'oc', which is not in this experiment"),
    ({"learning_rate": [1e-4]}, "is not a sweep key"),
    ({"ppo.learning_rate": []}, "must be a non-empty list of values"),
    ({"ppo.learning_rate": 1e-4}, "must be a non-empty list of values"),
    ({"ppo.learning_rate": [1e-4, 1e-4]}, "is listed twice"),
    ({"baseline.stein.phi_lr": [-1.0]}, "sweep.'baseline.stein.phi_lr' value -1.0: "),
    ({"ppo.clip_range": [-0.2]}, "sweep.'ppo.clip_range' value -0.2: ppo.clip_range must be > 0"),
    ({"baseline.stein.objective": ["a/b"]}, "gives the variant name"),
    ({}, "[sweep] is empty"),
])
def test_bad_sweeps_name_the_key_and_what_is_valid(sweep, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")):
        experiment_from_document({**DOC, "sweep": sweep})


def test_sweep_variants_run_and_resume_like_any_baseline(tmp_path):
    doc = {k: v for k, v in DOC.items() if k != "baseline"}
    exp = experiment_from_document({**doc, "baselines": ["vpi"], "sweep": {"ppo.learning_rate": [1e-4]}})
    first = run_experiment(exp, tmp_path, workers=1, console=QUIET, command=["test"])
    assert sorted(r["baseline"] for r in first.completed) == ["vpi", "vpi-ppo.learning_rate-0.0001"]
    assert (tmp_path / "Pendulum-v1" / "vpi-ppo.learning_rate-0.0001" / "seed-0" / "result.json").is_file()
    again = run_experiment(experiment_from_document(exp.raw), tmp_path, workers=1, console=QUIET)
    assert (again.skipped, again.completed) == (2, [])


def test_cell_settings_apply_to_one_env_baseline_cell_only():
    doc = {**DOC, "envs": ["Pendulum-v1", "MountainCarContinuous-v0"],
           "cell": {"Pendulum-v1": {"stein": {"phi_lr": 2e-3, "ppo": {"learning_rate": 1e-4}}}}}
    trials = {(t.env_id, t.baseline): t for t in experiment_from_document(doc).trials()}
    mine = trials["Pendulum-v1", "stein"]
    assert (mine.ppo.learning_rate, mine.baseline_config.phi_lr, mine.baseline_config.phi_steps) == (
        1e-4, 2e-3, 2)
    other = trials["MountainCarContinuous-v0", "stein"]
    assert (other.ppo.learning_rate, other.baseline_config.phi_lr) == (3e-4, 5e-4)
    assert trials["Pendulum-v1", "vpi"].ppo.learning_rate == 3e-4


@pytest.mark.parametrize(("extra", "message"), [
    ({"cell": {"Nope-v0": {}}}, "names an env not in this experiment"),
    ({"cell": {"Pendulum-v1": {"oc": {}}}}, "names a baseline not in this experiment"),
    ({"cell": {"Pendulum-v1": {"stein": {"phi_lrr": 1.0}}}}, "unknown key 'cell.Pendulum-v1.stein.phi_lrr'"),
    ({"cell": {"Pendulum-v1": {"stein": {"ppo": {"n_step": 3}}}}}, "unknown key 'cell.Pendulum-v1.stein.ppo.n_step'"),
    ({"cell": {"Pendulum-v1": {"stein": {"use": "vpi"}}}}, "a cell cannot change which baseline runs"),
    ({"baseline": {"stein": {"ppo": {"n_step": 3}}}}, "unknown key 'baseline.stein.ppo.n_step'"),
    ({"baseline": {"stein": {"ppo": 3}}}, "baseline.stein.ppo must be a table of PPO keys"),
    ({"baseline": {"stein": {"ppo": {"batch_size": 4096}}}}, "exceeds the rollout size"),
])
def test_bad_cell_and_variant_ppo_settings_are_named(extra, message):
    with pytest.raises(ConfigError, match=message):
        experiment_from_document({**DOC, **extra})
