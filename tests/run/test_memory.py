"""Units sized to the machine's memory: the estimates, the split, the refusal, and that a cell split
by a small memory budget trains every seed to the numbers of one unit."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from rich.console import Console

from pgbaselines.baselines import MemoryRequest, get_baseline_class
from pgbaselines.baselines._replay import replay_bytes
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.execute import work_units
from pgbaselines.run.memory import (
    MIB,
    PROCESS_BYTES,
    MemoryBudget,
    cell_estimates,
    harness_seed_bytes,
    memory_plan,
    memory_request,
    parse_size,
)
from pgbaselines.run.runner import run_experiment

QUIET = Console(stderr=True, quiet=True)
DOC = {
    "name": "mem",
    "engine": "vectorized",
    "envs": ["Pendulum-v1"],
    "baselines": ["qprop"],
    "seeds": [0, 1, 2],
    "iterations": 2,
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    "eval": {"every_iterations": 1, "episodes": 2},
    "save_model": False,
}
REQUEST = MemoryRequest(obs_dim=3, obs_itemsize=4, act_dim=1, n_envs=2, n_steps=64, iterations=2,
                        policy_parameters=1000)


@pytest.mark.parametrize(("text", "expected"), [
    ("8G", 8 * 2**30), ("512M", 512 * MIB), ("2.5GiB", int(2.5 * 2**30)), ("1000000", 1_000_000), ("64k", 65536),
    (" 3 gb ", 3 * 2**30),
])
def test_sizes_parse(text: str, expected: int) -> None:
    assert parse_size(text) == expected


@pytest.mark.parametrize("text", ["", "0", "-1G", "8X", "G", "1.2.3M", "eight"])
def test_bad_sizes_are_one_line(text: str) -> None:
    with pytest.raises(ConfigError, match=r"--memory-limit must be a positive size such as 8G"):
        parse_size(text)


def test_replay_buffer_is_the_rows_the_trial_fills() -> None:
    # per transition: obs and next obs (2 × 3 × 4 bytes) + action, reward, done, timeout (4 × 4 bytes) = 40
    assert replay_bytes(1_000_000, REQUEST) == 2 * 64 * 2 * 40  # 128 rows filled of 500,000 per env column
    assert replay_bytes(100, REQUEST) == 50 * 2 * 40  # capacity 100 // 2 envs = 50 rows, full
    longer = MemoryRequest(**{**REQUEST.__dict__, "iterations": 10_000})
    assert replay_bytes(1_000_000, longer) == 500_000 * 2 * 40  # the whole capacity


def test_baseline_estimates_rank_as_their_state() -> None:
    per_seed = {name: get_baseline_class(name).memory_per_seed(get_baseline_class(name).Config(), REQUEST)
                for name in ("vpi", "stein", "qprop", "oc")}
    assert per_seed["vpi"] == 0
    assert per_seed["qprop"] > per_seed["stein"] > 0 and per_seed["oc"] > 0
    qprop = get_baseline_class("qprop")
    assert per_seed["qprop"] - per_seed["stein"] >= replay_bytes(1_000_000, REQUEST)
    assert qprop.memory_per_process(qprop.Config(), REQUEST) == 3 * replay_bytes(1_000_000, REQUEST)
    # the interface's default for a plug-in: a network pair the policy's size with gradients and Adam
    from pgbaselines.baselines import Baseline

    assert Baseline.memory_per_seed(None, REQUEST) == 4 * 4 * 1000


def test_harness_counts_policy_and_rollout() -> None:
    trial = experiment_from_document(DOC).trials()[0]
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    request = memory_request(trial, env.observation_space, env.action_space)
    env.close()
    # policy 3→64→64→1 plus log σ, critic 3→64→64→1: (4·64 + 65·64 + 65) · 2 + 1
    assert (request.obs_dim, request.act_dim, request.policy_parameters) == (3, 1, 2 * (256 + 4160 + 65) + 1)
    bytes_ = harness_seed_bytes(trial, request)
    assert bytes_ > 12 * 4 * request.policy_parameters + 2 * 64 * (3 * 4 + 4 * 10)


def test_units_never_exceed_what_fits() -> None:
    trials = experiment_from_document({**DOC, "seeds": list(range(7))}).trials()
    key = trials[0].cell_key()
    assert [len(u) for u in work_units(trials, 1, None, {key: 3})] == [3, 3, 1]
    assert [len(u) for u in work_units(trials, 1, 2, {key: 3})] == [2, 2, 2, 1]  # the smaller cap wins
    assert [len(u) for u in work_units(trials, 1, 5, {key: 3})] == [3, 3, 1]
    est = cell_estimates(trials)[key]
    assert est.process >= PROCESS_BYTES and est.seed > 0
    for seeds_fit in (1, 2, 3, 6):
        limit = est.of(seeds_fit) + est.seed // 2
        units, lines = memory_plan(trials, 2, memory_limit=2 * limit)  # two workers share it
        assert max(len(u) for u in units) == min(seeds_fit, 4)  # two workers: the cell in two chunks of ≤ 4
        assert sorted(t.seed for u in units for t in u) == list(range(7))
        assert all(est.of(len(u)) <= MemoryBudget.of(2, 2 * limit).per_unit for u in units)
        assert f"at most {seeds_fit} fit" in lines[1]


def test_a_seed_that_does_not_fit_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    exp = experiment_from_document(DOC)
    est = cell_estimates(exp.trials())[exp.trials()[0].cell_key()]
    with pytest.raises(ConfigError, match=r"Pendulum-v1/qprop: one seed is estimated at .* each unit has .* "
                                          r"\(--memory-limit .* / 1 worker\(s\)\); use fewer --workers"):
        run_experiment(exp, tmp_path / "run", workers=1, console=QUIET, memory_limit=est.of(1) - 1)
    assert not (tmp_path / "run").exists()


def test_units_split_by_memory_train_what_one_unit_trains(tmp_path: Path, csv_numbers) -> None:
    exp = experiment_from_document(DOC)
    est = cell_estimates(exp.trials())[exp.trials()[0].cell_key()]
    shown = io.StringIO()
    split = run_experiment(exp, tmp_path / "split", workers=1, memory_limit=est.of(2) + est.seed // 2,
                           console=Console(file=shown, width=200))
    assert "2 unit(s) of K = 2, 1" in shown.getvalue() and "at most 2 fit" in shown.getvalue()
    whole = run_experiment(exp, tmp_path / "whole", workers=1, memory_limit="64G", console=QUIET)
    assert len(split.completed) == len(whole.completed) == 3 and not split.failed and not whole.failed
    for seed in (0, 1, 2):
        rel = Path(f"Pendulum-v1/qprop/seed-{seed}")
        for name in ("progress.csv", "eval.csv"):
            assert csv_numbers(tmp_path / "split" / rel / name) == csv_numbers(tmp_path / "whole" / rel / name)
