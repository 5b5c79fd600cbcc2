"""Optuna studies of a tuning plan: storage, resume, the worker loop and the snapshot.

Storage: an Optuna RDB storage. By default a SQLite file in the run folder (``studies.db``: an
embedded database, nothing to start); any database URL Optuna supports lets several processes
or machines tune the same studies at once (Optuna's own distributed mode: every process runs
the same ``pgbaselines tune`` command with the same ``--storage`` and its own ``--out``).

Resume: the studies are loaded by name (``load_if_exists``); finished tuning trials are kept.
Every running trial records a heartbeat (Optuna's ``heartbeat_interval``); one whose process
died (``kill -9``, a lost machine) is marked FAIL by whichever process looks next, once its
heartbeat is older than the grace period, and Optuna's ``RetryHeartbeatStaleTrialCallback``
enqueues its parameters again, so it is retried. With the default storage the run folder's lock
proves that no other process can be running a trial, so a RUNNING trial found there is dead and
is failed and re-enqueued at once, without waiting for the grace period.

Budget: a study stops at ``tune.trials`` finished (complete or pruned) trials. Several workers
can start a trial each at that boundary; only the first ``tune.trials`` finished trials by
number count (for the best settings and the report), so every study counts the same number.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import signal
import sys
import time
import traceback
import warnings
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.core.atomic_io import exit_with_parent
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.processes import workers_ignore_sigint
from pgbaselines.tune.objective import Objective, evaluations_per_run
from pgbaselines.tune.plan import StudyCell, TuningPlan, tuning_trial

DEFAULT_DB = "studies.db"
HEARTBEAT_SECONDS = 20
GRACE_SECONDS = 90  # a RUNNING trial whose heartbeat is older is dead
GRACE_VARIABLE = "PGBASELINES_TUNE_GRACE_SECONDS"  # another grace period (the heartbeat: a quarter of it)


def heartbeat_and_grace() -> tuple[int, int]:
    """(heartbeat interval, grace period) [s]: the defaults, or the grace period given in the
    environment variable ``GRACE_VARIABLE`` (every process of a study should use the same)."""
    text = os.environ.get(GRACE_VARIABLE)
    if text is None:
        return HEARTBEAT_SECONDS, GRACE_SECONDS
    if not text.strip().isdigit() or not 4 <= int(text) <= 86_400:
        raise ConfigError(f"{GRACE_VARIABLE}={text!r}: give whole seconds in [4, 86400]")
    return max(1, int(text) // 4), int(text)
OPEN_ATTEMPTS = 4  # to open a storage (tables being created by another process meanwhile)
MAX_RETRIES = 3  # a trial killed this often with the same parameters is not retried again
DIGEST_ATTR = "pgbaselines_digest"


def default_storage(run_dir: Path) -> str:
    return f"sqlite:///{(Path(run_dir) / DEFAULT_DB).resolve()}"


def masked(url: str) -> str:
    """The URL without its password (it is printed and written to tuned.toml)."""
    try:
        from sqlalchemy.engine import make_url

        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return url.split("@")[-1] if "@" in url else url


def quiet_optuna() -> None:
    """Our own one line per trial instead of Optuna's INFO log; experimental-API notes off."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    # a trial stopped by Ctrl-C/SIGTERM is no failure to explain with a traceback (it is retried)
    logger = logging.getLogger("optuna.study._optimize")
    if not any(isinstance(f, _NoInterrupts) for f in logger.filters):
        logger.addFilter(_NoInterrupts())


class _NoInterrupts(logging.Filter):
    """Drops Optuna's two warnings about a trial failed by ``KeyboardInterrupt``."""

    def __init__(self) -> None:
        super().__init__()
        self.after_interrupt = False

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and isinstance(record.exc_info[1], KeyboardInterrupt):
            self.after_interrupt = True
            return False
        if self.after_interrupt and "failed with value" in record.getMessage():
            self.after_interrupt = False
            return False
        return True


class StorageUnopenable(ConfigError):
    """A study database that exists (or is named) but cannot be opened; ``reason`` is the
    driver's one line, for a caller that names the database its own way."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


def open_storage(url: str) -> Any:
    """An ``optuna.storages.RDBStorage`` with heartbeats and retries, or a ConfigError."""
    import optuna
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import IntegrityError, ProgrammingError

    quiet_optuna()
    hint = ("give sqlite:///PATH (a file, created if missing) or another database URL Optuna supports, e.g. "
            "postgresql+psycopg://USER:PASSWORD@HOST/DB or mysql+pymysql://USER:PASSWORD@HOST/DB")
    try:
        parsed = make_url(url)
    except Exception:
        raise ConfigError(f"--storage {url!r} is not a database URL; {hint}") from None
    sqlite = parsed.get_backend_name() == "sqlite"
    if sqlite and parsed.database in (None, "", ":memory:"):
        raise ConfigError(f"--storage {url!r} is an in-memory database, which no other process sees and which "
                          f"cannot be resumed; {hint}")
    heartbeat, grace = heartbeat_and_grace()
    for attempt in range(OPEN_ATTEMPTS):
        try:
            return optuna.storages.RDBStorage(
                url, engine_kwargs={"connect_args": {"timeout": 60}} if sqlite else {},  # several local writers
                heartbeat_interval=heartbeat, grace_period=grace,
                heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(
                    max_retry=MAX_RETRIES),
            )
        except Exception as err:
            # processes started at once on a new database race to create its tables: the loser
            # fails (an integrity error of the server's catalogue) and simply tries again
            if attempt + 1 < OPEN_ATTEMPTS and isinstance(err, IntegrityError | ProgrammingError):
                time.sleep(0.5 * (attempt + 1))
                continue
            reason = f"{type(err).__name__}: {(str(err).splitlines() or [type(err).__name__])[0]}"
            raise StorageUnopenable(f"--storage {masked(url)!r} cannot be opened ({reason}); {hint}",
                                    reason) from None
    raise AssertionError("unreachable")


def study_digest(plan: TuningPlan, cell: StudyCell) -> str:
    """What a study's trials mean: the space, seeds, metric and the cell's own trial settings."""
    base = tuning_trial(cell, {}, 0, plan.spec.iterations).digest()
    return hashlib.sha256(f"{plan.spec.study_digest(cell.baseline)}:{base}".encode()).hexdigest()[:16]


def _sampler(plan: TuningPlan, salt: list[int]) -> Any:
    """TPE seeded from the tuning seed and the study's history length, so a resumed study
    samples what an uninterrupted one would have (one worker), not the first trial again."""
    import optuna

    seed = int(np.random.SeedSequence([plan.spec.sampler_seed, *salt]).generate_state(1)[0])
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=plan.spec.startup_trials, constant_liar=True)


def _pruner(plan: TuningPlan, cell: StudyCell) -> Any:
    import optuna

    if plan.spec.pruner == "none":
        return optuna.pruners.NopPruner()
    return optuna.pruners.MedianPruner(n_startup_trials=max(1, plan.spec.startup_trials),
                                       n_warmup_steps=evaluations_per_run(plan, cell) // 2)


def check_existing(plan: TuningPlan, storage: Any, url: str) -> None:
    """Refuse, before anything is written, a storage whose study of the same name was made for
    another space or other trial settings."""
    import optuna

    names = {s.study_name: s for s in optuna.study.get_all_study_summaries(storage, include_best_trial=False)}
    for cell in plan.cells:
        summary = names.get(cell.study_name)
        stored = summary.user_attrs.get(DIGEST_ATTR) if summary else None
        if stored is not None and stored != study_digest(plan, cell):
            raise ConfigError(f"study {cell.study_name!r} in {masked(url)} was made for another search space or "
                              "other trial settings; tune into another --out (its own studies.db) or another "
                              "--storage, or give the experiment another name")


def load_studies(plan: TuningPlan, storage: Any, create: bool = False) -> dict[str, Any]:
    """The plan's studies by name; ``create`` makes missing ones, marks them with the plan's
    digest and enqueues the cell's own settings as trial 0 when they lie in the space."""
    import optuna

    out = {}
    for i, cell in enumerate(plan.cells):
        study = optuna.create_study(study_name=cell.study_name, storage=storage, direction="maximize",
                                    load_if_exists=True, sampler=_sampler(plan, [i, 0]), pruner=_pruner(plan, cell))
        if create and DIGEST_ATTR not in study.user_attrs:
            study.set_user_attr(DIGEST_ATTR, study_digest(plan, cell))
            for key, value in (("env_id", cell.env_id), ("baseline", cell.baseline), ("metric", plan.spec.metric)):
                study.set_user_attr(key, value)
            defaults = cell.default_values()
            if defaults is not None:  # the defaults are a candidate: tuning never ends below them on its seeds
                study.enqueue_trial(defaults, user_attrs={"defaults": True}, skip_if_exists=True)
        out[cell.study_name] = study
    return out


def fail_dead_trials(studies: dict[str, Any]) -> list[str]:
    """Under the run folder's lock, with the folder's own storage: every RUNNING trial is dead
    (no process can hold it). Each is failed and its parameters re-enqueued, as Optuna's
    heartbeat check does after the grace period."""
    import optuna
    from optuna.trial import TrialState

    retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=MAX_RETRIES)
    out = []
    for name, study in studies.items():
        for frozen in study.get_trials(deepcopy=True, states=(TrialState.RUNNING,)):
            study.tell(frozen.number, state=TrialState.FAIL, skip_if_finished=True)
            retry(study, frozen)
            out.append(f"{name} trial {frozen.number}")
    return out


@dataclasses.dataclass(frozen=True)
class StudyState:
    counted: tuple[Any, ...]  # the first `trials` finished trials by number
    running: int
    failed: int
    best: Any | None  # the best complete counted trial

    def complete(self, n: int) -> bool:
        return len(self.counted) >= n


def study_state(study: Any, n: int) -> StudyState:
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    finished = sorted((t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)),
                      key=lambda t: t.number)[:n]
    complete = [t for t in finished if t.state == TrialState.COMPLETE]
    best = max(complete, key=lambda t: (t.value, -t.number)) if complete else None
    return StudyState(tuple(finished), sum(t.state == TrialState.RUNNING for t in trials),
                      sum(t.state == TrialState.FAIL for t in trials), best)


def _line(cell: StudyCell, frozen: Any, state: StudyState, n: int) -> str:
    value = f"{frozen.value:.4g}" if frozen.value is not None else "–"
    seeds = ", ".join(f"{v:.3g}" for v in frozen.user_attrs.get("seed_values", []))
    best = f"{state.best.value:.4g} (trial {state.best.number})" if state.best else "–"
    took = frozen.duration.total_seconds() if frozen.duration else float("nan")
    return (f"{cell.label} trial {frozen.number} {frozen.state.name.lower()}: {value} (seeds: {seeds or '–'}) "
            f"in {took:.0f} s; {len(state.counted)}/{n} counted, best {best}")


def work(plan: TuningPlan, url: str, run_dir: Path, worker: int = 0, workers: int = 1,
         stop_at: float | None = None) -> None:
    """Run tuning trials until every study has ``tune.trials`` finished or running ones, or,
    after its first trial, until the clock passes ``stop_at`` [s since the epoch] (``tune
    --stop-after``). Worker ``i`` starts at the i-th study, so parallel workers spread over the
    studies first."""
    import optuna
    from optuna.trial import TrialState

    storage = open_storage(url)
    studies = load_studies(plan, storage)
    n = plan.spec.trials
    cells = list(plan.cells)
    order = cells[worker % len(cells):] + cells[:worker % len(cells)]
    started = 0
    for cell in order:
        study = studies[cell.study_name]
        objective = Objective(plan, cell, run_dir)

        def report(study: Any, frozen: Any, cell: StudyCell = cell) -> None:
            print(_line(cell, frozen, study_state(study, n), n), file=sys.stderr, flush=True)

        while True:
            # before counting: a trial whose process died elsewhere is not "running" (Optuna fails
            # it once its heartbeat is older than the grace period and re-enqueues its parameters)
            optuna.storages.fail_stale_trials(study)
            state = study_state(study, n)
            if len(state.counted) + state.running >= n:
                break
            if started and stop_at is not None and time.time() >= stop_at:
                return
            started += 1
            if state.failed > 2 * n + MAX_RETRIES:  # a setting that always fails would loop forever
                raise ConfigError(f"{cell.label}: {state.failed} tuning trials failed; see error.txt in "
                                  f"{run_dir / 'trials'} and fix the experiment or the space")
            study.sampler = _sampler(plan, [cells.index(cell), len(study.get_trials(deepcopy=False)), worker])
            objective.current = None
            try:
                # a ConfigError is a setting the baseline refuses (e.g. a V_oc failing its acceptance
                # check): that trial fails and another is sampled; anything else stops the tuning
                study.optimize(objective, n_trials=1, catch=(ConfigError,), callbacks=[report], gc_after_trial=True)
            except KeyboardInterrupt:
                if objective.current is not None:  # Optuna failed it; retry it like a killed one
                    frozen = study.get_trials(deepcopy=True)[objective.current]
                    if frozen.state == TrialState.FAIL:
                        optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=MAX_RETRIES)(study, frozen)
                raise


def _watch_parent() -> None:
    """A worker whose parent died (``kill -9``) exits instead of running on unsupervised; its
    running trial then goes stale and is retried on resume."""
    exit_with_parent(os.getppid())


def _stop(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _worker_main(errors: Any, document: dict[str, Any], trials: int, url: str, run_dir: str, worker: int,
                 workers: int, stop_at: float | None) -> None:
    """A spawned worker: rebuilds the plan from the resolved document and works; its error goes
    back to the parent as one line (the parent prints it and stops the other workers)."""
    from pgbaselines.run.config import experiment_from_document
    from pgbaselines.tune.plan import make_plan

    _watch_parent()
    signal.signal(signal.SIGTERM, _stop)  # the parent's way to stop it: handled as Ctrl-C (retry recorded)
    try:
        work(make_plan(experiment_from_document(document), trials), url, Path(run_dir), worker, workers, stop_at)
    except ConfigError as err:
        errors.put(("config", str(err)))
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)
    except BaseException as err:
        traceback.print_exc()
        errors.put(("error", f"tuning worker {worker}: {type(err).__name__}: {err}"))
        sys.exit(1)


def run_workers(plan: TuningPlan, url: str, run_dir: Path, workers: int, stop_at: float | None = None) -> None:
    """``workers`` processes (spawned: clean torch state, not daemonic, as the OC dataset build
    starts its own) on the same storage; 1 runs in-process. When one fails the others stop."""
    if workers <= 1:
        try:
            work(plan, url, run_dir, stop_at=stop_at)
        except ConfigError:
            raise
        except Exception as err:  # as a worker process reports it: one line, the traceback is in error.txt
            raise RuntimeError(f"{type(err).__name__}: {err}") from err
        return
    ctx = get_context("spawn")
    errors = ctx.SimpleQueue()
    procs = [ctx.Process(target=_worker_main, args=(errors, dict(plan.experiment.raw), plan.spec.trials, url,
                                                    str(run_dir), i, workers, stop_at)) for i in range(workers)]
    started: list[Any] = []  # a Ctrl-C held back while they start is raised once the last is up
    try:
        with workers_ignore_sigint():  # Ctrl-C is the parent's: it stops them with SIGTERM
            for proc in procs:
                proc.start()
                started.append(proc)
        while any(p.is_alive() for p in procs) and not any(p.exitcode not in (None, 0) for p in procs):
            time.sleep(0.5)
    except KeyboardInterrupt:
        for proc in started:  # each fails its running trial, re-enqueues its parameters and exits
            if proc.is_alive():
                proc.terminate()
        for proc in started:
            proc.join(timeout=30)
        raise
    finally:
        for proc in started:
            if proc.is_alive():
                proc.terminate()  # its running trial is failed and retried on resume
            proc.join()
    if not errors.empty():
        kind, message = errors.get()
        raise ConfigError(message) if kind == "config" else RuntimeError(message)
    failed = [p.exitcode for p in procs if p.exitcode != 0]
    if failed:
        raise RuntimeError(f"a tuning worker exited with code {failed[0]}")
