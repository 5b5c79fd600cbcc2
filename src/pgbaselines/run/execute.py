"""The units of work of every backend: one sb3-engine trial, or the pending seeds of one
vectorised cell (or a chunk of them), run from scratch in their folders.

The local pool and Ray both call ``execute_unit`` with the trials' plain dicts (picklable,
nothing executable), so a trial's result does not depend on where it ran; a vectorised seed's
result does not depend on which other seeds shared its unit (``tests/engine``).
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from pgbaselines.core.atomic_io import exit_with_parent, output_root
from pgbaselines.run.config import TrialConfig
from pgbaselines.run.failures import failure
from pgbaselines.run.store import RunStore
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
    """Run one unit from scratch; per trial its result or its failure (``run.failures``: its
    ``error.txt`` written, naming the seed). A failure of one seed of a vectorised cell is that
    seed's alone; an error of the whole unit (an env that raises, a bug) fails each of its trials.
    A retried unit (Ray reruns a task whose worker died) keeps the seeds its first attempt
    finished: each trial is written once, and a seed's numbers do not depend on its unit."""
    with output_root(Path(run_dir)):  # nothing below the run folder is written through a link
        store = RunStore(Path(run_dir))
        every = [TrialConfig.from_dict(d) for d in trial_dicts]
        finished = {i: _stored_result(store, t) for i, t in enumerate(every) if store.is_complete(t)}
        trials = [t for i, t in enumerate(every) if i not in finished]
        if not trials:
            return [finished[i] for i in range(len(every))]
        fresh = _sb3_trial(trials[0], store) if len(trials) == 1 and trials[0].engine != "vectorized" \
            else _cell(trials, store)
        results = iter(fresh)
        return [finished[i] if i in finished else next(results) for i in range(len(every))]


def _stored_result(store: RunStore, trial: TrialConfig) -> dict[str, Any]:
    result, problem = read_json_file(store.trial_dir(trial) / "result.json")
    if problem is not None or not isinstance(result, dict):
        raise RuntimeError(f"{store.trial_dir(trial)}: complete, yet its result.json cannot be read: {problem}")
    # as ``TrialRecorder.finish`` returned it: JSON stores its NaN figures as null
    return {k: math.nan if v is None else v for k, v in result.items()}


def _sb3_trial(trial: TrialConfig, store: RunStore) -> list[dict[str, Any]]:
    folder = store.begin_trial(trial)
    try:
        return train_unit([trial], [folder])
    except Exception as err:
        return [failure(trial, folder, f"{type(err).__name__}: {err}", traceback.format_exc())]


def _cell(trials: list[TrialConfig], store: RunStore) -> list[dict[str, Any]]:
    """The seeds of a vectorised unit, from fresh folders. When a batched hook raises
    (``GroupFault``: no seed named), each half of the seeds is trained again from scratch, and
    so on until the seed whose group raises is alone and fails by itself; the others end as they
    would in any cell (a seed's numbers do not depend on its cell), at the cost of about
    ``log2 K`` reruns of parts of the cell up to the fault."""
    from pgbaselines.engine.faults import GroupFault  # torch loads in the worker, not the scheduler

    folders = [store.begin_trial(t) for t in trials]
    try:
        return train_unit(trials, folders)
    except GroupFault as fault:
        if len(trials) == 1:
            return [failure(trials[0], folders[0], str(fault), fault.details)]
        half = len(trials) // 2
        return _cell(trials[:half], store) + _cell(trials[half:], store)
    except Exception as err:
        reason = f"the cell of {len(trials)} seed(s) failed: {type(err).__name__}: {err}"
        return [failure(t, f, reason, traceback.format_exc()) for t, f in zip(trials, folders, strict=True)]


def train_unit(trials: Sequence[TrialConfig], folders: Sequence[Path],
               on_evaluation: Callable[[int, dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Train one unit into its folders (each holding its config.json) by the trials' engine: the
    one place that picks it, for ``run`` and ``tune`` alike. An sb3 unit is one trial
    (``run_trial``), a vectorised one the seeds of one cell (``run_cell``). ``on_evaluation(i,
    row)`` gets trial i's eval.csv rows as they are written; returns each trial's result."""
    if trials and trials[0].engine != "vectorized":
        if len(trials) != 1:
            raise ValueError(f"an sb3 unit is one trial, got {len(trials)}")
        from pgbaselines.run.trial import run_trial  # torch and SB3 load in the worker, not the scheduler

        return [run_trial(trials[0], folders[0], None if on_evaluation is None else lambda row: on_evaluation(0, row))]
    from pgbaselines.run.cell import run_cell

    return run_cell(trials, folders, on_evaluation)


def worker_init(parent_pid: int) -> None:
    """A pool worker's first act: it dies with the process that started it (``kill -9`` of the
    main ``run`` alone), so it never writes into the folder once that process's lock is gone."""
    exit_with_parent(parent_pid)


def execute_trial(trial_dict: dict[str, Any], run_dir: str) -> dict[str, Any]:
    """Run one trial from scratch in its folder (a unit of one); its result or failure."""
    return execute_unit([trial_dict], run_dir)[0]
