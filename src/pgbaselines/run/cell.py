"""Every seed of one grid cell trained by the vectorised engine, each seed into its own folder.

The trials must differ only in their seed (``TrialConfig.cell_key``) and run with
``engine = "vectorized"``. Each seed writes the files of an sb3-engine trial (``TrialRecorder``):
``progress.csv`` and ``eval.csv`` as it trains, then ``model.zip`` and ``result.json``. The seeds
of a cell finish together, so a cell killed mid-training leaves no seed complete and reruns whole;
a seed whose result exists is not part of the rerun.

A seed that fails (``engine.faults``) stops alone: its ``error.txt`` is written when it fails, it
records nothing more, and the others train to the end and are saved; its outcome is a failure
(``run.failures``), so a rerun trains it alone. A batched hook that raises (``GroupFault``)
leaves the cell to ``run.execute``, which retrains its seeds in halves.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import torch as th

from pgbaselines.engine.cell import CellTrainer
from pgbaselines.run.config import TrialConfig
from pgbaselines.run.failures import failure
from pgbaselines.run.trial import TrialRecorder, build_model


def check_cell(trials: Sequence[TrialConfig]) -> None:
    if not trials:
        raise ValueError("a cell needs at least one trial")
    if any(t.engine != "vectorized" for t in trials):
        raise ValueError("run_cell trains trials of engine = 'vectorized' only")
    keys = {t.cell_key() for t in trials}
    if len(keys) != 1:
        raise ValueError("the trials of one cell must differ only in their seed")
    seeds = [t.seed for t in trials]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a cell's seeds must be distinct, got {seeds}")


def run_cell(trials: Sequence[TrialConfig], folders: Sequence[Path],
             on_evaluation: Callable[[int, dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Train the cell's seeds together; returns each seed's result (``result.json``), or its
    failure (``run.failures``, its ``error.txt`` written). ``on_evaluation(i, row)`` gets seed i's
    eval.csv rows as they are written, every live seed's after each evaluation (an exception it
    raises ends the cell)."""
    check_cell(trials)
    th.set_num_threads(1)
    started = time.perf_counter()
    first = trials[0]
    recorders = [TrialRecorder(t, f, started, None if on_evaluation is None else partial(on_evaluation, i))
                 for i, (t, f) in enumerate(zip(trials, folders, strict=True))]
    models = [build_model(t) for t in trials]
    trainer = CellTrainer(models, [t.seed for t in trials], first.env_id, first.env_config, first.ppo,
                          first.env_seeding, first.device)
    trainer.plan(first.iterations)
    failed: dict[int, dict[str, Any]] = {}
    try:
        for _ in range(first.iterations):
            for recorder, metrics in zip(recorders, trainer.iterate(), strict=True):
                if metrics is not None:
                    recorder.record_iteration(metrics)
            for i, fault in trainer.faults.faults.items():
                if i not in failed:  # written at once: a cell killed later still says why the seed stopped
                    failed[i] = failure(trials[i], folders[i], fault.reason, fault.details)
            alive = trainer.faults.alive_indices()
            if not alive:
                break
            if recorders[alive[0]].evaluation_due():
                results = trainer.evaluate(first.eval.episodes, first.eval.seed_offset, first.eval.deterministic,
                                           recorders[alive[0]].iteration)
                for i in alive:
                    recorders[i].record_evaluation(results[i], trainer.num_timesteps)
        out = []
        for i, (trial, folder, recorder) in enumerate(zip(trials, folders, recorders, strict=True)):
            if i in failed:
                out.append(failed[i])
                continue
            if trial.save_model:
                trainer.save(i, folder / "model.zip")
            out.append(recorder.finish(trainer.num_timesteps, trainer.baselines[i].trial_info(), len(trials)))
        return out
    finally:
        trainer.close()
