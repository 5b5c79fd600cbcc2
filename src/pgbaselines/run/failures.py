"""A failed trial, the same under both engines: its ``error.txt`` and the one line the runner shows.

``error.txt`` starts with one line naming the seed, the cell, how many iterations it had recorded
and the reason (``seed 3 of CarNav-v1/vpi failed after 1 iteration: …``), then the details (the
traceback). A unit of work hands back, per trial, its result or a failure ``{"error": line}``
(``failure``, ``split_outcome``): a failed seed of a vectorised cell costs that seed alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pgbaselines.run.config import TrialConfig
from pgbaselines.run.store import atomic_write_text

ERROR_KEY = "error"


def recorded_iterations(folder: Path) -> int:
    """Rows of the trial's ``progress.csv`` (0 when it has none)."""
    path = folder / "progress.csv"
    if not path.is_file():
        return 0
    with path.open("rb") as fh:
        return max(0, sum(chunk.count(b"\n") for chunk in iter(lambda: fh.read(1 << 16), b"")) - 1)


def failure(trial: TrialConfig, folder: Path, reason: str, details: str = "") -> dict[str, str]:
    """Write the trial's ``error.txt``; returns the unit's outcome for it."""
    done = recorded_iterations(folder)
    cell = f"{trial.env_id.removeprefix('pgbaselines/')}/{trial.baseline}"
    line = (f"seed {trial.seed} of {cell} failed after {done} iteration{'' if done == 1 else 's'}: "
            f"{' '.join(reason.split())}")
    atomic_write_text(folder / "error.txt", line + "\n" + (f"\n{details}" if details else ""))
    return {ERROR_KEY: line}


def split_outcome(outcome: dict[str, Any]) -> tuple[dict[str, Any] | None, str | None]:
    """(result, None) of a trial that completed, (None, error line) of one that failed."""
    if set(outcome) == {ERROR_KEY}:
        return None, str(outcome[ERROR_KEY])
    return outcome, None
