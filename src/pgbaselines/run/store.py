"""The run store: one folder per run, one sub-folder per trial, every file written atomically.

Layout::

    RUN_DIR/
      experiment.toml      the resolved experiment (after --set/--envs/… selections)
      run.json             command lines, git revision, package versions, machine facts
      <env>/<baseline>/seed-<k>/
        config.json        the resolved TrialConfig and its digest (written first)
        progress.csv       one row per PPO iteration (appended while the trial runs)
        eval.csv           one row per periodic evaluation
        model.zip          the trained BaselinePPO (with the baseline's own state)
        result.json        written last, atomically

A trial is complete when its folder passes ``trial_files.trial_problem`` (every file parses and
is consistent with the stored config and its digest). A folder without ``result.json`` is
half-written and is redone from scratch on resume; one with a ``result.json`` that fails the
check is moved aside to ``RUN_DIR/damaged/`` and redone; a complete trial is never redone. A
run folder holding a different experiment is refused unless ``force`` (one that differs only in
what the report alone reads — claims, excluded seeds, bootstrap replicates — resumes and records
the new values).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import platform
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import tomli_w

from pgbaselines.core.atomic_io import (
    append_text,
    atomic_write_text,
    locked_file,
    make_folder,
    move,
    output_root,
    refuse_links,
    remove_file,
    remove_tree,
)

# the suite's one atomic write (fsync'ed, umask mode); atomic_write_bytes is re-exported for the report
from pgbaselines.core.atomic_io import atomic_write_bytes as atomic_write_bytes
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.core.limits import load_json
from pgbaselines.run.claims import CLAIM_KEY, EXCLUDED_KEY
from pgbaselines.run.config import BOOTSTRAP_REPS_KEY, Experiment, TrialConfig
from pgbaselines.run.json_files import atomic_write_json as atomic_write_json

# the trial folder's layout and its completeness check, re-exported for the runner and the report
from pgbaselines.run.trial_files import env_slug as env_slug
from pgbaselines.run.trial_files import expected_eval_rows as expected_eval_rows
from pgbaselines.run.trial_files import trial_problem as trial_problem

TRACKED_PACKAGES = (
    "pgbaselines", "stable-baselines3", "torch", "gymnasium", "numpy", "casadi", "highway-env",
    "pandas", "rliable", "matplotlib", "ray", "gymnasium-robotics", "mujoco",  # the last two: PointMaze (robotics)
)


LOCK_NAME = ".lock"  # held (flock: atomic_io.locked_file) while a command writes the folder; removed after
HOLDER_NAME = ".lock.json"  # who holds it: pid, host, start time, command
TRIAL_FILES = ("config.json", "progress.csv", "eval.csv", "model.zip", "result.json", "error.txt", "tensorboard")


def trial_dir(run_dir: Path, trial: TrialConfig) -> Path:
    return run_dir / env_slug(trial.env_id) / trial.baseline / f"seed-{trial.seed}"


def git_revision() -> str:
    """The source's commit (``-dirty`` with uncommitted changes), read without writing anything
    in the repository (``--no-optional-locks``: ``git status`` would refresh ``.git/index``)."""
    root = Path(__file__).resolve().parent.parent
    git = ["git", "--no-optional-locks", "-C", str(root)]
    try:
        rev = subprocess.run(
            [*git, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            [*git, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def package_versions() -> dict[str, str]:
    out = {}
    for name in TRACKED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo), else what `platform` knows."""
    with contextlib.suppress(OSError), open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
        for line in f.read(1 << 16).splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                return value.strip()
    return platform.processor() or platform.machine()


def machine_facts() -> dict[str, Any]:
    # the CPU and torch's kernel set are recorded because a trial's float results (and, after
    # enough iterations, its all-or-nothing outcomes) have been seen to differ between machines
    # with the same code and packages (README, Run folders)
    import torch  # a run has it loaded already; the report never calls this

    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.machine(),
        "cpu_model": _cpu_model(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpus": os.cpu_count(),
        "hostname": platform.node(),
    }


# what only the report reads: a run folder whose experiment differs in these alone holds the same
# trials, resumes, and records the new values (so the report states the current claims)
REPORT_ONLY_KEYS = (CLAIM_KEY, EXCLUDED_KEY, BOOTSTRAP_REPS_KEY)


def _trial_part(text: str) -> dict[str, Any]:
    """An experiment.toml without its report-only keys."""
    return {k: v for k, v in tomllib.loads(text).items() if k not in REPORT_ONLY_KEYS}


class RunStore:
    """A run folder for one experiment."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = Path(run_dir)

    # ---- the run as a whole ------------------------------------------------------------------
    def prepare(self, experiment: Experiment, command: list[str], force: bool = False) -> None:
        """Create the folder, or check that it holds the same experiment (resume)."""
        self.check_experiment(experiment, force=force)
        self.record_invocation(experiment, command, time.strftime("%Y-%m-%dT%H:%M:%S%z"))

    def check_experiment(self, experiment: Experiment, force: bool = False) -> None:
        """Refuse a folder that holds another experiment (unless ``force``); writes nothing, so a
        run refused after this check (a V_oc that fails acceptance) leaves the folder as it was."""
        toml_path = self.run_dir / "experiment.toml"
        new_toml = tomli_w.dumps(dict(experiment.raw))
        if toml_path.exists():
            try:
                old_toml = toml_path.read_text()
                same = old_toml == new_toml or _trial_part(old_toml) == _trial_part(new_toml)
            except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
                same = False  # unreadable: treated as another experiment
            if not same and not force:
                raise ConfigError(
                    f"{self.run_dir} holds a different experiment ({toml_path}); "
                    "choose another --out or pass --force to reuse it"
                )
            if same and force:
                raise ConfigError(f"--force: {self.run_dir} holds this very experiment; rerun without --force "
                                  "to resume it")
            if force:
                done = [str(p.relative_to(self.run_dir)) for p in self.trial_folders()
                        if (p / "result.json").exists()]
                print(f"--force: {len(done)} finished trial folder(s) of the other experiment will be moved to "
                      f"{self.run_dir / 'damaged'} when their cells rerun" + (f": {', '.join(done)}" if done else ""),
                      file=sys.stderr)

    def record_invocation(self, experiment: Experiment, command: list[str], started: str) -> None:
        """Write ``experiment.toml`` and append this invocation (begun at ``started``) to ``run.json``."""
        atomic_write_text(self.run_dir / "experiment.toml", tomli_w.dumps(dict(experiment.raw)))
        run_info = self.run_info()
        run_info.setdefault("invocations", []).append(
            {
                "command": command,
                "started": started,
                "git_revision": git_revision(),
                "packages": package_versions(),
                "machine": machine_facts(),
            }
        )
        run_info["experiment"] = experiment.name
        atomic_write_json(self.run_dir / "run.json", run_info)

    def run_info(self) -> dict[str, Any]:
        """The invocation log; a damaged one is kept aside as ``run.json.damaged`` and restarted."""
        path = self.run_dir / "run.json"
        if not path.exists():
            return {}
        try:
            info = load_json(path)
            invocations = info.get("invocations", []) if isinstance(info, dict) else None
            if isinstance(invocations, list) and all(isinstance(i, dict) for i in invocations):
                return info
        except (OSError, ConfigError):
            pass
        move(path, path.with_name("run.json.damaged"))
        print(f"{path} was unreadable; kept as run.json.damaged, a new invocation log starts", file=sys.stderr)
        return {}

    def record_progress(self, wall_seconds: float, trials_done: int) -> None:
        """After each finished trial: how far this invocation got, so that one interrupted
        later (Ctrl-C, kill, a lost machine) still tells how long it ran."""
        self._update_invocation({"wall_seconds_so_far": wall_seconds, "trials_done": trials_done})

    def finish_invocation(self, wall_seconds: float, trials_run: int, trials_left: int = 0) -> None:
        """``trials_left``: not started because ``run --stop-after`` had passed."""
        fields: dict[str, Any] = {"wall_seconds": wall_seconds, "trials_run": trials_run}
        if trials_left:
            fields["trials_left"] = trials_left
        self._update_invocation(fields)

    def _update_invocation(self, fields: dict[str, Any]) -> None:
        info = self.run_info()
        if info.get("invocations"):
            info["invocations"][-1].update(fields)
            atomic_write_json(self.run_dir / "run.json", info)

    # ---- trials ------------------------------------------------------------------------------
    def trial_dir(self, trial: TrialConfig) -> Path:
        return trial_dir(self.run_dir, trial)

    def is_complete(self, trial: TrialConfig) -> bool:
        return trial_problem(self.trial_dir(trial), trial.digest()) is None

    def begin_trial(self, trial: TrialConfig) -> Path:
        """A fresh folder for the trial. A half-written one (no result.json) is removed; one that
        claimed to be complete but fails ``trial_problem`` is moved aside to ``RUN_DIR/damaged/``
        (kept for inspection, outside the trial layout) with a note of why."""
        folder = self.trial_dir(trial)
        with output_root(self.run_dir):
            self.check_links(trial)
            for level in (folder.parent.parent, folder.parent):  # a file where the env or baseline folder goes
                if level.exists() and not level.is_dir():
                    self._move_aside(level, "a file, not a folder of trial folders")
            if folder.exists():
                if not folder.is_dir():
                    self._move_aside(folder, "a file, not a trial folder")
                elif (folder / "result.json").exists():
                    self._move_aside(folder, trial_problem(folder, trial.digest()))
                else:
                    remove_tree(folder)
            make_folder(folder)
            # the resolved config (digested) and the package versions that ran it (recorded only)
            atomic_write_json(folder / "config.json", {"digest": trial.digest(), "trial": trial.to_dict(),
                                                       "packages": package_versions()})
        return folder

    def _move_aside(self, path: Path, why: str | None) -> None:
        """``path`` (a trial folder that claimed to be complete, or a file where the layout needs a
        folder) into ``RUN_DIR/damaged/`` with a note of why: kept, never deleted."""
        aside = self.run_dir / "damaged" / path.relative_to(self.run_dir).parent / (
            f"{path.name}.{time.strftime('%Y%m%dT%H%M%S')}.{os.getpid()}")
        move(path, aside if path.is_dir() else aside / path.name)  # a file: into a folder of its own
        atomic_write_text(aside / "WHY.txt", f"moved aside by a resume: {why}\n")

    def check_links(self, trial: TrialConfig) -> None:
        """``ConfigError`` naming a symbolic link where the trial's folder, its files or the
        ``damaged/`` folder it may be moved to would be written (checked before any trial runs)."""
        folder = self.trial_dir(trial)
        with output_root(self.run_dir):
            for path in (folder, *(folder / n for n in TRIAL_FILES),
                         self.run_dir / "damaged" / folder.relative_to(self.run_dir).parent):
                refuse_links(path)

    def trial_folders(self) -> list[Path]:
        return sorted(p.parent for p in self.run_dir.glob("*/*/seed-*/config.json"))


class CsvAppender:
    """Appends rows to a CSV whose header is fixed by the first row (later rows may only use
    those keys; missing ones are empty). Flushed every row so a live run can be watched."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fields: list[str] | None = None

    def append(self, row: Mapping[str, Any]) -> None:
        new = self._fields is None
        if new:
            self._fields = list(row)
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=self._fields or [], extrasaction="ignore")
        if new:
            writer.writeheader()
        writer.writerow(dict(row))
        append_text(self.path, buffer.getvalue())


def read_csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def write_csv(path: Path, rows: Iterable[Mapping[str, Any]], fields: list[str]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow(dict(row))
    atomic_write_text(path, buffer.getvalue())




class RunLock:
    """One writer per run folder. The lock is an OS file lock, so a killed holder (even by
    ``kill -9``) releases it at once and the next command takes it over; the holder file is then
    stale and simply rewritten. A second writer gets a ``ConfigError`` naming the holder. While
    held, the folder is an output root: no write below it goes through a symbolic link. On
    release the lock and holder files are removed (no litter in the folder)."""

    def __init__(self, run_dir: Path, command: list[str] | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.command = command or sys.argv
        self._stack = contextlib.ExitStack()

    def holder(self) -> str:
        try:
            h = json.loads((self.run_dir / HOLDER_NAME).read_text())
            return f"pid {h['pid']} on {h['host']} since {h['started']} ({' '.join(map(str, h['command']))})"
        except (OSError, ValueError, KeyError, TypeError, RecursionError):
            return "another process (no readable holder file)"

    def __enter__(self) -> RunLock:
        stack = self._stack
        try:
            stack.enter_context(output_root(self.run_dir))
            for name in (LOCK_NAME, HOLDER_NAME):
                refuse_links(self.run_dir / name)
            try:
                stack.enter_context(locked_file(self.run_dir / LOCK_NAME, blocking=False, remove=True))
            except BlockingIOError:
                for _ in range(20):  # the holder writes its file right after taking the lock
                    if (self.run_dir / HOLDER_NAME).exists():
                        break
                    time.sleep(0.05)
                raise ConfigError(f"{self.run_dir} is in use by {self.holder()}; wait for it to finish "
                                  "or use another --out") from None
            stack.callback(remove_file, self.run_dir / HOLDER_NAME)
            atomic_write_json(self.run_dir / HOLDER_NAME, {"pid": os.getpid(), "host": platform.node(),
                                                           "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                                           "command": list(self.command)})
        except BaseException:
            stack.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()
