"""The grid runner: every (env, baseline, seed) trial of an experiment, resumable.

Trials that are complete in the run folder (``result.json`` present, same config digest) are
skipped; half-written ones are redone from scratch. Trials run in-process (``workers=1``) or in
a local process pool (one torch thread per worker), or on Ray (``backend="ray"``, see
``ray_backend``). The unit of work is one sb3 trial or one vectorised cell (or a chunk of its
seeds, ``execute.work_units``); each backend runs the same ``execute_unit``, so the results are
identical.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from rich.console import Console

from pgbaselines.baselines import Baseline
from pgbaselines.core.atomic_io import output_root, remove_empty_folder, remove_tree
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.core.errors import one_line
from pgbaselines.run.config import Experiment, TrialConfig
from pgbaselines.run.deadline import Deadline
from pgbaselines.run.display import RunDisplay, describe
from pgbaselines.run.env_contract import check_api, check_task_spec
from pgbaselines.run.execute import execute_unit, worker_init
from pgbaselines.run.failures import split_outcome
from pgbaselines.run.memory import memory_plan, parse_size
from pgbaselines.run.out_folders import refuse_foreign, refuse_nested
from pgbaselines.run.processes import terminate_pool, workers_ignore_sigint
from pgbaselines.run.store import RunLock, RunStore

BACKENDS = ("local", "ray")


@dataclass
class RunSummary:
    run_dir: Path
    total: int
    skipped: int
    completed: list[dict[str, Any]] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)  # (trial folder, error line)
    wall_seconds: float = 0.0
    left: int = 0  # trials not started because ``stop_after`` had passed (a rerun resumes them)


def prepare_shared(pending: list[TrialConfig], workers: int, console: Console) -> None:
    """Run each baseline's ``prepare`` once per distinct (env, env config, baseline config)."""
    from pgbaselines.baselines import get_baseline_class
    from pgbaselines.envs import make_env, task_spec_of

    seen: set[str] = set()
    for trial in pending:
        d = trial.to_dict()
        key = json.dumps([trial.env_id, d["env_config"], trial.baseline_class, d["baseline_config"]], sort_keys=True)
        if key in seen:
            continue
        seen.add(key)
        cls = get_baseline_class(trial.baseline_class)
        if cls.prepare.__func__ is Baseline.prepare.__func__:
            continue  # nothing to prepare
        env = make_env(trial.env_id, trial.env_config)
        spec = task_spec_of(env)
        env.close()
        facts = cls.prepare(trial.baseline_config, spec, workers)
        if facts:
            described = ", ".join(f"{k}={v}" for k, v in facts.items())
            console.print(f"prepared {trial.baseline} for {trial.env_id}: {described}")


# What the harness's MLP policy (SB3 ``MlpPolicy``) takes; anything else (a Dict or Tuple of
# spaces, text, graphs) needs a wrapper that flattens it, e.g. in an env adapter (envs/adapters.py).
POLICY_SPACES = ("Box", "Discrete", "MultiDiscrete", "MultiBinary")


def _space_problem(env_id: str, kind: str, space: Any) -> str | None:
    import gymnasium as gym

    valid = tuple(getattr(gym.spaces, name) for name in POLICY_SPACES)
    if isinstance(space, valid):
        return None
    shown = " ".join(repr(space).split())
    shown = shown if len(shown) <= 80 else shown[:77] + "…"
    return (f"{env_id} has the {kind} space {shown}; the suite's policy takes {', '.join(POLICY_SPACES)} "
            "spaces: flatten it (gymnasium.wrappers.FlattenObservation) in an env adapter (envs/adapters.py)")


def check_requirements(trials: list[TrialConfig]) -> None:
    """What each baseline needs from its env (spaces the policy takes, continuous actions, a
    TaskSpec), checked once per (env, env config, baseline), and that each baseline can be built
    from its config, before anything is written or run: a plug-in env or baseline that cannot
    take part is refused in one line instead of failing in every trial."""
    import gymnasium as gym

    from pgbaselines.baselines import get_baseline_class
    from pgbaselines.envs import make_env, task_spec_of

    envs: dict[str, tuple[Any, Any]] = {}
    built: set[str] = set()
    for trial in trials:
        cls = get_baseline_class(trial.baseline_class)
        d = trial.to_dict()
        key = json.dumps([trial.env_id, d["env_config"]], sort_keys=True, default=str)
        if key not in envs:
            envs[key] = _env_spaces(trial, make_env, task_spec_of)
        observations, actions, spec = envs[key]
        for kind, space in (("observation", observations), ("action", actions)):
            if (problem := _space_problem(trial.env_id, kind, space)) is not None:
                raise ConfigError(problem)
        vectorized = trial.engine == "vectorized"  # stacks SB3's diagonal-Gaussian policy: Box actions only
        if cls.requires_continuous_actions and not isinstance(actions, gym.spaces.Box):
            raise ConfigError(f"baseline {trial.baseline!r} needs a continuous (Box) action space; "
                              f"{trial.env_id} has {actions}")
        if cls.requires_task_spec and spec is None:
            raise ConfigError(f"baseline {trial.baseline!r} needs the env's TaskSpec (RL info); "
                              f"{trial.env_id} has none")
        if vectorized and not isinstance(actions, gym.spaces.Box):
            raise ConfigError(f"engine = 'vectorized' needs a continuous (Box) action space; {trial.env_id} has "
                              f"{actions}; use engine = 'sb3' for it")
        config_key = json.dumps([trial.baseline_class, d["baseline_config"]], sort_keys=True, default=str)
        if config_key not in built:
            built.add(config_key)
            _check_constructible(trial, cls)


def _env_spaces(trial: TrialConfig, make_env: Callable[..., Any], task_spec_of: Callable[[Any], Any]) -> tuple:
    """(observation space, action space, TaskSpec) of one env built from the trial's config, its
    API and TaskSpec checked (``env_contract``); an env that cannot be built or breaks the
    contract (a plug-in's) is one ``ConfigError`` line naming it."""
    from pgbaselines.envs.adapters import adapter_of

    try:
        env = make_env(trial.env_id, trial.env_config)
    except ConfigError:
        raise
    except Exception as err:
        raise ConfigError(f"env {trial.env_id!r} cannot be built: {one_line(err)}") from None
    try:
        spec = task_spec_of(env)
        if _space_problem(trial.env_id, "observation", env.observation_space) is None:
            check_api(trial.env_id, env)  # a Dict observation is refused by the caller, in its own words
        if spec is not None:
            adapter = adapter_of(trial.env_id)
            declared = None if adapter is None else adapter.task_spec(trial.env_config)
            check_task_spec(trial.env_id, spec, env.observation_space, declared)
        return env.observation_space, env.action_space, spec
    finally:
        env.close()


def _check_constructible(trial: TrialConfig, cls: type[Baseline]) -> None:
    """Build the baseline once from its config (``__init__`` only: no networks, no env) so that
    one that raises is refused before any trial starts."""
    try:
        cls(trial.baseline_config)
    except ConfigError:
        raise
    except Exception as err:
        raise ConfigError(f"baseline {trial.baseline!r} ({cls.__module__}.{cls.__qualname__}) cannot be built "
                          f"from its config: {one_line(err)}") from None


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


MAX_WORKERS = 1024  # processes of one machine's pool (the OS limits a semaphore and open files long before 2**31)


def checked_workers(workers: int | None) -> int:
    """``--workers`` of ``run``, ``tune`` and ``calibrate`` (None: the machine's cores), or one
    ``ConfigError`` line naming the valid range."""
    n = default_workers() if workers is None else workers
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_WORKERS:
        raise ConfigError(f"--workers must be >= 1 and at most {MAX_WORKERS:,}, got {n}")
    return n


def _label(trial: TrialConfig) -> str:
    return f"{trial.env_id.removeprefix('pgbaselines/')}/{trial.baseline}/seed-{trial.seed}"


def _run_local(
    units: list[list[TrialConfig]], run_dir: Path, workers: int, on_start: Callable[[TrialConfig], None],
    on_done: Callable[[TrialConfig, dict[str, Any] | None, str | None], None], deadline: Deadline,
) -> None:
    """Every unit, or those started before ``deadline`` passed (the running ones finish); the
    first unit of each worker starts whatever the deadline, so every invocation makes progress."""

    def may_start(units_started: int) -> bool:
        return units_started < workers or not deadline.passed()

    def finish(unit: list[TrialConfig], results: list[dict[str, Any]] | None, error: str | None) -> None:
        for i, trial in enumerate(unit):
            if results is None:
                on_done(trial, None, error)
            else:
                on_done(trial, *split_outcome(results[i]))

    if workers <= 1:
        _run_in_process(units, run_dir, may_start, on_start, finish)
    else:
        _run_in_pool(units, run_dir, workers, may_start, on_start, finish)


_Finish = Callable[[list[TrialConfig], list[dict[str, Any]] | None, str | None], None]


def _run_in_process(units: list[list[TrialConfig]], run_dir: Path, may_start: Callable[[int], bool],
                    on_start: Callable[[TrialConfig], None], finish: _Finish) -> None:
    """``_run_local`` with one worker: each unit in this process, one after the other."""
    for i, unit in enumerate(units):
        if not may_start(i):
            return
        for trial in unit:
            on_start(trial)
        try:
            results = execute_unit([t.to_dict() for t in unit], str(run_dir))
        except Exception as err:
            finish(unit, None, f"{type(err).__name__}: {err}")
        except BaseException:
            discard_unfinished(run_dir, [unit])
            raise
        else:
            finish(unit, results, None)


def _run_in_pool(units: list[list[TrialConfig]], run_dir: Path, workers: int, may_start: Callable[[int], bool],
                 on_start: Callable[[TrialConfig], None], finish: _Finish) -> None:
    """``_run_local`` with several workers: a process pool kept full while units may start."""
    # spawn: clean workers (no forked torch/casadi state); each runs one torch thread.
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=worker_init,
                             initargs=(os.getpid(),)) as pool:
        queue = list(units)
        running: dict[Future[list[dict[str, Any]]], list[TrialConfig]] = {}
        try:
            while running or (queue and may_start(len(units) - len(queue))):
                while queue and len(running) < workers and may_start(len(units) - len(queue)):
                    unit = queue.pop(0)
                    with workers_ignore_sigint():  # Ctrl-C is the main process's to handle
                        future = pool.submit(execute_unit, [t.to_dict() for t in unit], str(run_dir))
                        running[future] = unit  # before a held-back Ctrl-C is raised at the block's end
                    for trial in unit:
                        on_start(trial)
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    unit = running.pop(future)
                    err = future.exception()
                    finish(unit, None if err else future.result(), f"{type(err).__name__}: {err}" if err else None)
        except BaseException:
            terminate_pool(pool)
            discard_unfinished(run_dir, list(running.values()))
            raise


def discard_unfinished(run_dir: Path, units: list[list[TrialConfig]]) -> None:
    """After an interrupt: the folders of the interrupted units' trials that did not finish are
    removed (a resume would redo them from scratch anyway), so nothing half-written remains."""
    store = RunStore(run_dir)
    with output_root(run_dir):
        for unit in units:
            for trial in unit:
                folder = store.trial_dir(trial)
                if folder.is_dir() and not folder.is_symlink() and not store.is_complete(trial):
                    remove_tree(folder)


def run_experiment(
    experiment: Experiment,
    run_dir: Path,
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
    force: bool = False,
    command: list[str] | None = None,
    console: Console | None = None,
    max_cell_seeds: int | None = None,
    stop_after: float | None = None,
    only: Callable[[TrialConfig], bool] | None = None,
    memory_limit: int | str | None = None,
) -> RunSummary:
    """Run every missing trial of ``experiment`` into ``run_dir`` (``max_cell_seeds``: at most
    that many seeds of a vectorised cell per unit of work, ``execute.work_units``; ``stop_after``
    [s]: start no unit after that much wall time, ``deadline``; ``only``: the trials of the grid
    to run now, e.g. a round of ``until_decided``; the folder records the whole grid;
    ``memory_limit`` [bytes, or a size such as "8G"]: what the run's units may use together,
    default the memory available, ``memory.memory_plan``)."""
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if stop_after is not None and backend == "ray":
        raise ConfigError("--stop-after works with the local backend only (Ray is handed every unit at once)")
    workers = checked_workers(workers)
    console = console or Console(stderr=True)
    if max_cell_seeds is not None and not 1 <= max_cell_seeds <= 2**31 - 1:
        raise ConfigError(f"--max-cell-seeds must be >= 1 (and below 2**31), got {max_cell_seeds}")
    if isinstance(memory_limit, str):
        memory_limit = parse_size(memory_limit)
    check_requirements(experiment.trials())  # every trial config resolved and checked before anything is written
    refuse_nested(run_dir)
    refuse_foreign(run_dir)
    fresh = not run_dir.exists()
    try:
        with RunLock(run_dir, command or sys.argv):
            return _run_locked(experiment, run_dir, workers, backend, address, force, command, console,
                               max_cell_seeds, Deadline(stop_after), only, memory_limit)
    except ConfigError:
        if fresh:
            remove_empty_folder(run_dir)  # refused before anything was written: no empty folder left behind
        raise


def _run_locked(experiment: Experiment, run_dir: Path, workers: int, backend: str, address: str | None,
                force: bool, command: list[str] | None, console: Console,
                max_cell_seeds: int | None = None, deadline: Deadline | None = None,
                only: Callable[[TrialConfig], bool] | None = None, memory_limit: int | None = None) -> RunSummary:
    store = RunStore(run_dir)
    store.check_experiment(experiment, force=force)
    trials = [t for t in experiment.trials() if only is None or only(t)]
    pending = [t for t in trials if not store.is_complete(t)]
    for trial in pending:  # a link placed in the folder is refused before any trial runs
        store.check_links(trial)
    units, plan = memory_plan(pending, workers, max_cell_seeds, memory_limit)  # may refuse: nothing written yet
    for line in plan:
        console.print(line, markup=False, highlight=False, soft_wrap=True)
    started, started_at = time.perf_counter(), time.strftime("%Y-%m-%dT%H:%M:%S%z")
    prepare_shared(pending, workers, console)  # may refuse (a V_oc failing acceptance): nothing written yet
    store.record_invocation(experiment, command or sys.argv, started_at)
    summary = RunSummary(run_dir=run_dir, total=len(trials), skipped=len(trials) - len(pending))

    with RunDisplay(pending, store.trial_dir, console) as display:

        def on_done(trial: TrialConfig, result: dict[str, Any] | None, error: str | None) -> None:
            if result is not None:
                summary.completed.append(result)
                display.finished(trial, _label(trial), True, describe(result, display.rate_columns(trial)))
            else:
                error = " ".join((error or "unknown error").split())  # one line (a message may span several)
                error = error if len(error) <= 300 else error[:297] + "…"
                summary.failed.append((str(store.trial_dir(trial)), error))
                display.finished(trial, _label(trial), False, error)
            store.record_progress(time.perf_counter() - started, len(summary.completed) + len(summary.failed))

        if backend == "ray":
            from pgbaselines.run.ray_backend import run_on_ray

            run_on_ray(units, run_dir, address=address, on_start=display.started, on_done=on_done)
        else:
            _run_local(units, run_dir, workers, display.started, on_done, deadline or Deadline())

    summary.wall_seconds = time.perf_counter() - started
    run = len(summary.completed) + len(summary.failed)
    summary.left = len(pending) - run
    store.finish_invocation(summary.wall_seconds, run, summary.left)
    return summary
