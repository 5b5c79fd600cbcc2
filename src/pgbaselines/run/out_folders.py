"""Where a command may write its run folder or report: checks of ``--out`` made before anything
is written, each refusing in one line that names what is wrong and what is valid."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.store import HOLDER_NAME, LOCK_NAME, RunStore


def refuse_nested(run_dir: Path) -> None:
    """A run or tuning folder inside another one (``--out runs/quick/report``) would be mixed into
    it, and replaced with the report folder it sits in: refused in one line naming the outer one."""
    target = Path(run_dir).resolve()
    for outer in target.parents:
        if (outer / "experiment.toml").is_file() and (outer / "run.json").is_file():  # what prepare writes
            raise ConfigError(f"--out {run_dir} lies inside the run folder {outer} (it holds experiment.toml and "
                              "run.json); give a folder of its own, outside any run folder")


def refuse_foreign(run_dir: Path, leftovers: Sequence[str] = ()) -> None:
    """A ``--out`` that is a folder of other files (not a run folder: no experiment.toml) would get
    the run's files mixed among them: refused in one line naming a few of its entries. Empty or new
    folders are fine, and so are the files a command writes before experiment.toml (the lock, and
    the caller's ``leftovers``), which an interrupted first invocation can leave behind."""
    folder = Path(run_dir)
    if not folder.is_dir() or (folder / "experiment.toml").exists():
        return
    allowed = {LOCK_NAME, HOLDER_NAME, *leftovers}
    others = sorted(p.name for p in folder.iterdir() if p.name not in allowed)
    if others:
        shown = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
        raise ConfigError(f"--out {run_dir} is a folder of other files ({shown}) and not a run folder (no "
                          "experiment.toml); give a new or empty folder, or a run folder to resume")


def refuse_report_in_trials(run_dir: Path, out: Path) -> None:
    """A report folder inside its run folder's trial layout (``RUN/<env>/…``) or ``damaged/`` would
    sit among the trials it summarises: refused in one line. ``RUN/report`` (the default) or any
    other folder of its own is fine."""
    run, target = Path(run_dir).resolve(), Path(out).resolve()
    if not target.is_relative_to(run) or target == run:
        return
    top = run / target.relative_to(run).parts[0]
    trial_tops = {p.parents[1] for p in RunStore(run).trial_folders()}  # <env>/<baseline>/seed-k → <env>
    if top in trial_tops or top.name == "damaged":
        raise ConfigError(f"--out {out} lies inside the trials of {run_dir} ({top.name}/); give a folder outside "
                          f"the trial layout, e.g. {Path(run_dir) / 'report'}")
