"""The unit of work of every backend: run one trial from scratch in its folder.

The local pool and Ray both call ``execute_trial`` with the trial's plain dict (picklable,
nothing executable), so a trial's result does not depend on where it ran.
"""

from __future__ import annotations

import traceback
from pathlib import Path
from typing import Any

from pgbaselines.run.config import TrialConfig
from pgbaselines.run.store import RunStore, atomic_write_text


def execute_trial(trial_dict: dict[str, Any], run_dir: str) -> dict[str, Any]:
    """Run one trial from scratch in its folder; a failure leaves its traceback in ``error.txt``."""
    from pgbaselines.run.trial import run_trial  # torch and SB3 load in the worker, not the scheduler

    trial = TrialConfig.from_dict(trial_dict)
    store = RunStore(Path(run_dir))
    folder = store.begin_trial(trial)
    try:
        return run_trial(trial, folder)
    except Exception:
        atomic_write_text(folder / "error.txt", traceback.format_exc())
        raise
