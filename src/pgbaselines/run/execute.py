"""The units of work of every backend: one sb3-engine trial, or the pending seeds of one
vectorised cell (or a chunk of them), run from scratch in their folders.

The local pool and Ray both call ``execute_unit`` with the trials' plain dicts (picklable,
nothing executable), so a trial's result does not depend on where it ran; a vectorised seed's
result does not depend on which other seeds shared its unit (``tests/engine``).
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pgbaselines.core.atomic_io import exit_with_parent, output_root
from pgbaselines.run.config import TrialConfig
from pgbaselines.run.store import RunStore, atomic_write_text
from pgbaselines.run.trial_files import read_json_file


def work_units(pending: list[TrialConfig], workers: int, max_cell_seeds: int | None = None,
               fits: Mapping[str, int] | None = None) -> list[list[TrialConfig]]:
    """Pending trials grouped into units: each sb3 trial alone; the vectorised trials of one cell
    together, split into equal chunks when there are fewer cells than workers (so that
    ``--workers 2`` on one cell still uses two processes) and into chunks of at most
    ``max_cell_seeds`` seeds if given, or of at most ``fits[cell_key]`` (the seeds that fit in a
    worker's memory, ``memory.memory_plan``) where that is smaller (a cell saves its seeds when it
    ends, so smaller units lose less to an interrupt and hold less memory; a seed's numbers do not
    depend on its unit). Units keep the grid's order."""
    units = _cell_units(pending, workers)
    if max_cell_seeds is None and not fits:
        return units
    out: list[list[TrialConfig]] = []
    for unit in units:
        caps = [c for c in (max_cell_seeds, (fits or {}).get(unit[0].cell_key())) if c is not None]
        size = max(1, min(caps)) if caps else len(unit)
        out.extend(unit[i:i + size] for i in range(0, len(unit), size))
    return out


def _cell_units(pending: list[TrialConfig], workers: int) -> list[list[TrialConfig]]:
    cells: dict[str, list[TrialConfig]] = {}
    units: list[list[TrialConfig]] = []
    for trial in pending:
        if trial.engine != "vectorized":
            units.append([trial])
            continue
        key = trial.cell_key()
        if key not in cells:
            cells[key] = []
            units.append(cells[key])
        cells[key].append(trial)
    n_cells = len(cells)
    if not n_cells or n_cells >= workers:
        return units
    out: list[list[TrialConfig]] = []
    for unit in units:
        if unit[0].engine != "vectorized":
            out.append(unit)
            continue
        chunks = min(len(unit), math.ceil(workers / n_cells))
        size = math.ceil(len(unit) / chunks)
        out.extend(unit[i:i + size] for i in range(0, len(unit), size))
    return out


def execute_unit(trial_dicts: list[dict[str, Any]], run_dir: str) -> list[dict[str, Any]]:
    """Run one unit from scratch; a failure leaves its traceback in each trial's ``error.txt``."""
    with output_root(Path(run_dir)):  # nothing below the run folder is written through a link
        return _execute(trial_dicts, run_dir)


def _execute(trial_dicts: list[dict[str, Any]], run_dir: str) -> list[dict[str, Any]]:
    store = RunStore(Path(run_dir))
    every = [TrialConfig.from_dict(d) for d in trial_dicts]
    # A retried unit (Ray reruns a task whose worker died) keeps the seeds its first attempt
    # finished: each trial is written once, and a seed's numbers do not depend on its unit.
    finished = {i: _stored_result(store, t) for i, t in enumerate(every) if store.is_complete(t)}
    trials = [t for i, t in enumerate(every) if i not in finished]
    if not trials:
        return [finished[i] for i in range(len(every))]
    results = iter(_run_fresh(store, trials))
    return [finished[i] if i in finished else next(results) for i in range(len(every))]


def _stored_result(store: RunStore, trial: TrialConfig) -> dict[str, Any]:
    result, problem = read_json_file(store.trial_dir(trial) / "result.json")
    if problem is not None or not isinstance(result, dict):
        raise RuntimeError(f"{store.trial_dir(trial)}: complete, yet its result.json cannot be read: {problem}")
    # as ``TrialRecorder.finish`` returned it: JSON stores its NaN figures as null
    return {k: math.nan if v is None else v for k, v in result.items()}


def _run_fresh(store: RunStore, trials: list[TrialConfig]) -> list[dict[str, Any]]:
    folders = [store.begin_trial(t) for t in trials]
    try:
        if len(trials) == 1 and trials[0].engine != "vectorized":
            from pgbaselines.run.trial import run_trial  # torch and SB3 load in the worker, not the scheduler

            return [run_trial(trials[0], folders[0])]
        from pgbaselines.run.cell import run_cell

        return run_cell(trials, folders)
    except Exception:
        for folder in folders:
            atomic_write_text(folder / "error.txt", traceback.format_exc())
        raise


def worker_init(parent_pid: int) -> None:
    """A pool worker's first act: it dies with the process that started it (``kill -9`` of the
    main ``run`` alone), so it never writes into the folder once that process's lock is gone."""
    exit_with_parent(parent_pid)


def execute_trial(trial_dict: dict[str, Any], run_dir: str) -> dict[str, Any]:
    """Run one trial from scratch in its folder (a unit of one)."""
    return execute_unit([trial_dict], run_dir)[0]
