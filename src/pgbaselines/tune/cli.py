"""``pgbaselines tune EXPERIMENT``: equal-budget Optuna tuning of every (env, baseline) cell.

Registered in ``pgbaselines.cli``, so it is imported at every start-up: what it needs beyond typer
is imported when it runs (each import says what it would load at start-up).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated

import tomli_w
import typer
from rich.console import Console

from pgbaselines.core.config_tools import ConfigError


def tune_command(
    experiment: Annotated[str, typer.Argument(
        help="Packaged experiment with a tune table (tune-quick, tune-paper) or a TOML path.")],
    out: Annotated[Path | None, typer.Option(help="Tuning folder (default runs/<experiment>-tune).")] = None,
    storage: Annotated[str | None, typer.Option(
        help="Optuna database URL shared by several processes or machines (default: sqlite file OUT/studies.db).")
    ] = None,
    trials: Annotated[int | None, typer.Option(help="Tuning trials per (env, baseline) (default: tune.trials).")
    ] = None,
    workers: Annotated[int | None, typer.Option(help="Parallel tuning processes (default: the machine's cores).")
    ] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override, e.g. tune.trials=8.")] = None,
    stop_after: Annotated[str | None, typer.Option(
        help="Start no new tuning trial after this wall time (90m, 2h30m, 3600s; each worker's first starts "
             "anyway); running ones finish, a rerun resumes. Exit code 3 if trials are left.")] = None,
) -> None:
    """Tune every (env, baseline) cell with the same trials and env steps (Optuna), resumably, and
    write tuned.toml: each cell's best settings beside the defaults, for `pgbaselines run`."""
    from pgbaselines.run.config import load_experiment  # lazy: experiment parsing
    from pgbaselines.run.deadline import parse_duration
    from pgbaselines.run.out_folders import refuse_foreign, refuse_nested  # lazy: with the run store
    from pgbaselines.run.runner import check_requirements, checked_workers, prepare_shared  # lazy: torch, SB3
    from pgbaselines.run.store import RunLock, RunStore  # lazy: the run store
    from pgbaselines.tune import study as studies  # lazy: the study runner (optuna on use)
    from pgbaselines.tune.plan import make_plan  # lazy: the search spaces, with the run store
    from pgbaselines.tune.tuned import finish  # lazy: tuned.toml writing

    n_workers = checked_workers(workers)
    budget = None if stop_after is None else parse_duration(stop_after)
    exp = load_experiment(experiment, set_ or [])
    plan = make_plan(exp, trials)
    check_requirements([c.base for c in plan.cells])
    run_dir = out or Path("runs") / f"{exp.name}-tune"
    refuse_nested(run_dir)
    # the study database is opened before experiment.toml is written: a first invocation killed
    # in between leaves it (and SQLite's side files) alone in the folder
    refuse_foreign(run_dir, leftovers=[studies.DEFAULT_DB + suffix for suffix in ("", "-journal", "-wal", "-shm")])
    toml_path = run_dir / "experiment.toml"
    if toml_path.is_file() and toml_path.read_text(errors="replace") != tomli_w.dumps(dict(exp.raw)):
        raise ConfigError(f"{run_dir} holds {_what_folder(run_dir)} ({toml_path}); choose another --out")
    url = storage or studies.default_storage(run_dir)
    if storage is not None:  # the user's database: checked before the run folder is made
        studies.check_existing(plan, studies.open_storage(url), url)
    command = ["pgbaselines", *sys.argv[1:]]
    started = time.perf_counter()
    stop_at = None if budget is None else time.time() + budget  # [s since the epoch]: the workers' clock
    with RunLock(run_dir, command):  # a --out that cannot be a folder is refused before anything is printed
        backend = _open(url, run_dir if storage is None else None)
        for line in plan.parity_lines():
            print(line, file=sys.stderr, flush=True)
        studies.check_existing(plan, backend, url)  # before the invocation is recorded
        store = RunStore(run_dir)
        store.prepare(exp, command)
        found = studies.load_studies(plan, backend, create=True)
        if storage is None:  # our lock: no other process can be running a trial of this file
            for name in studies.fail_dead_trials(found):
                print(f"resume: {name} was left running by a killed process; marked failed and re-enqueued",
                      file=sys.stderr)
        print(f"storage: {studies.masked(url)}; {n_workers} worker(s) → {run_dir}", file=sys.stderr, flush=True)
        prepare_shared([c.base for c in plan.cells], n_workers, Console(stderr=True))
        try:
            studies.run_workers(plan, url, run_dir, n_workers, stop_at)
        except RuntimeError as err:
            print(f"error: {err} (tracebacks: error.txt under {run_dir / 'trials'})", file=sys.stderr)
            raise typer.Exit(1) from None
        path, lines = finish(plan, url, run_dir)
        store.finish_invocation(time.perf_counter() - started, 0)
    for line in lines:
        print(line, file=sys.stderr)
    if path is None and stop_at is not None and time.time() >= stop_at:
        print(f"stopped: --stop-after {stop_after} had passed with trials left; tuned.toml is written when every "
              "study has its trials: rerun the same command to resume", file=sys.stderr)
        raise typer.Exit(3)
    if path is None:
        print("tuned.toml not written: a study still has trials running in another process; rerun this command "
              "once they finish", file=sys.stderr)
        raise typer.Exit(1)
    print(f"tuned: {path} (evaluate: pgbaselines run {path})", file=sys.stderr)


def _what_folder(run_dir: Path) -> str:
    """What an ``--out`` that is not this experiment's tuning holds, in the refusal's words."""
    from pgbaselines.core.limits import load_toml
    from pgbaselines.tune import study as studies

    try:
        load_toml(run_dir / "experiment.toml")
    except (ConfigError, OSError):
        return "a damaged experiment.toml (unreadable or not TOML)"
    if not (run_dir / studies.DEFAULT_DB).exists():
        return "a run folder, not a tuning (no study database)"
    return "the tuning of a different experiment"


def _open(url: str, default_in: Path | None) -> object:
    """The study storage; the default database inside ``--out`` (``default_in``) that cannot be
    opened is named as that file, not as a ``--storage`` the user never gave."""
    from pgbaselines.tune import study as studies

    try:
        return studies.open_storage(url)
    except studies.StorageUnopenable as err:
        if default_in is None:
            raise
        raise ConfigError(f"{default_in / studies.DEFAULT_DB} cannot be opened as the tuning's study database "
                          f"({err.reason}); move it aside or choose another --out") from None
