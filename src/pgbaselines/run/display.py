"""What ``pgbaselines run`` shows while it runs: a live bar (rich) on a terminal, one line per
finished trial otherwise.

The bar counts PPO iterations, done over planned, across every pending trial: a finished trial
counts its planned iterations, a running one the rows of its ``progress.csv`` (each trial of
both engines appends one row per iteration as it trains; the file is read from where the last
look stopped, so a look costs the new bytes only). The ETA is elapsed × left / done, shown from
the first iteration on. The line of a finished trial gives its final evaluation return and, on
an env whose TaskSpec defines how its episodes end, the outcome rates (never a rate the env does
not define: a plain gymnasium env shows its return alone).
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from pgbaselines.envs.outcomes import COLLISION, SUCCESS, TRAP
from pgbaselines.run.config import TrialConfig

POLL_SECONDS = 1.0  # [s] between two looks at the running trials' progress.csv


class ProgressFile:
    """The number of iterations a trial's ``progress.csv`` holds (header excluded), read on."""

    def __init__(self, path: Path) -> None:
        self.path, self.offset, self.lines = path, 0, 0

    def iterations(self) -> int:
        try:
            with self.path.open("rb") as fh:
                fh.seek(0, 2)
                if fh.tell() < self.offset:  # a new file (the trial restarted from scratch)
                    self.offset, self.lines = 0, 0
                fh.seek(self.offset)
                new = fh.read()
        except OSError:  # not written yet, or its folder is being made afresh
            return max(0, self.lines - 1)
        self.offset += len(new)
        self.lines += new.count(b"\n")
        return max(0, self.lines - 1)


def outcome_columns(env_id: str, env_config: Any) -> tuple[str, ...]:
    """The rate columns a finished trial's line shows: success and collision on an env with a
    TaskSpec, trap too where it has a trap region; none on an env without one."""
    from pgbaselines.envs import make_env, task_spec_of

    env = make_env(env_id, env_config)
    try:
        spec = task_spec_of(env)
    finally:
        env.close()
    if spec is None:
        return ()
    outcomes = (SUCCESS, TRAP, COLLISION) if spec.trap is not None else (SUCCESS, COLLISION)
    return tuple(o.rate_column for o in outcomes)


def describe(result: dict[str, Any], rates: Iterable[str]) -> str:
    """``return=… success=… collision=… (… s)`` of a finished trial's result."""
    parts = [f"return={result['return']:.2f}"] if "return" in result else []
    parts += [f"{key.removesuffix('_rate')}={result[key]:.2f}" for key in rates if key in result]
    return " ".join(parts) + f" ({result.get('wall_seconds', 0.0):.0f} s)"


class RunDisplay:
    """Live progress of the pending ``trials``; ``folder(trial)`` is where a trial writes."""

    def __init__(self, trials: list[TrialConfig], folder: Callable[[TrialConfig], Path], console: Console) -> None:
        self.console, self.folder = console, folder
        self.live = console.is_terminal
        self.total_trials, self.trials_done = len(trials), 0
        self.planned = sum(t.iterations for t in trials)
        self.finished_iterations = 0
        self.running: dict[Path, tuple[TrialConfig, ProgressFile]] = {}
        self._columns: dict[str, tuple[str, ...]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started_at = time.perf_counter()
        self.progress = Progress(
            TextColumn("[bold]iterations"), BarColumn(), MofNCompleteColumn(),
            TextColumn("trials {task.fields[trials]}, running {task.fields[running]}"), TimeElapsedColumn(),
            TextColumn("ETA {task.fields[eta]}"), console=console, disable=not self.live)
        self.task = self.progress.add_task("iterations", total=max(self.planned, 1), trials=self._trials_text(),
                                           running=0, eta="–")

    def __enter__(self) -> RunDisplay:
        self.progress.__enter__()
        if self.live:
            self._thread = threading.Thread(target=self._poll_loop, name="run-progress", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.progress.__exit__(*exc)

    def _trials_text(self) -> str:
        return f"{self.trials_done}/{self.total_trials}"

    def started(self, trial: TrialConfig) -> None:
        folder = self.folder(trial)
        with self._lock:
            self.running[folder] = (trial, ProgressFile(folder / "progress.csv"))
        self.poll()

    def finished(self, trial: TrialConfig, label: str, ok: bool, detail: str) -> None:
        with self._lock:
            self.running.pop(self.folder(trial), None)
            self.finished_iterations += trial.iterations
            self.trials_done += 1
        self.poll()
        if not self.live and not self.console.quiet:
            print(f"{'done' if ok else 'FAILED'} {label}: {detail}", file=sys.stderr, flush=True)

    def done_iterations(self) -> int:
        """Iterations done across the finished and the running trials."""
        with self._lock:
            running = sum(min(f.iterations(), t.iterations) for t, f in self.running.values())
            return self.finished_iterations + running

    def poll(self) -> None:
        done = self.done_iterations()
        elapsed = time.perf_counter() - self.started_at
        eta = "–" if not done else _duration(elapsed * (self.planned - done) / done)
        self.progress.update(self.task, completed=done, trials=self._trials_text(), running=len(self.running),
                             eta=eta)

    def _poll_loop(self) -> None:
        while not self._stop.wait(POLL_SECONDS):
            self.poll()

    def rate_columns(self, trial: TrialConfig) -> tuple[str, ...]:
        key = json.dumps([trial.env_id, trial.to_dict()["env_config"]], sort_keys=True, default=str)
        if key not in self._columns:
            self._columns[key] = outcome_columns(trial.env_id, trial.env_config)
        return self._columns[key]


def _duration(seconds: float) -> str:
    seconds = round(seconds)
    hours, rest = divmod(seconds, 3600)
    return f"{hours}:{rest // 60:02d}:{rest % 60:02d}"
