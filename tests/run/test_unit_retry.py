"""A unit run again after its process died (Ray's retry of a task whose worker was killed) keeps
the seeds its first attempt finished: no trial is written twice, none is left half-written."""

from __future__ import annotations

import math
from pathlib import Path

from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.execute import execute_unit
from pgbaselines.run.store import RunStore

DOC = {
    "name": "retry",
    "engine": "vectorized",
    "envs": ["Pendulum-v1"],
    "baselines": ["vpi"],
    "seeds": [0, 1, 2],
    "iterations": 2,
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    "eval": {"every_iterations": 1, "episodes": 2},
    "save_model": False,
}


def comparable(result: dict) -> dict:
    return {k: "NaN" if isinstance(v, float) and math.isnan(v) else v for k, v in result.items()}


def test_a_rerun_unit_keeps_the_seeds_it_finished(tmp_path: Path, csv_numbers) -> None:
    trials = experiment_from_document(DOC).trials()
    store = RunStore(tmp_path)
    first = execute_unit([t.to_dict() for t in trials], str(tmp_path))
    # died after seed 0 finished, while seed 1 was being saved and seed 2 was not: seed 1 is
    # half-written (no result.json), seed 2 has only its training files
    (store.trial_dir(trials[1]) / "result.json").unlink()
    (store.trial_dir(trials[2]) / "result.json").unlink()
    kept = store.trial_dir(trials[0]) / "result.json"
    before = kept.stat()
    progress_before = [csv_numbers(store.trial_dir(t) / "progress.csv") for t in trials]
    again = execute_unit([t.to_dict() for t in trials], str(tmp_path))
    after = kept.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)  # not rewritten
    assert not (tmp_path / "damaged").exists()  # nor moved aside as a resume does with a stale one
    assert [r["seed"] for r in again] == [0, 1, 2]
    assert comparable(again[0]) == comparable(first[0])  # as the first attempt returned it, NaN included
    assert all(store.is_complete(t) for t in trials)
    assert [csv_numbers(store.trial_dir(t) / "progress.csv") for t in trials] == progress_before
    # every seed complete: a further rerun writes nothing
    mtimes = [(store.trial_dir(t) / "result.json").stat().st_mtime_ns for t in trials]
    assert [comparable(r) for r in execute_unit([t.to_dict() for t in trials], str(tmp_path))] == [
        comparable(r) for r in again]
    assert [(store.trial_dir(t) / "result.json").stat().st_mtime_ns for t in trials] == mtimes
