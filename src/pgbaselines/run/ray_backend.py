"""Run trials as Ray tasks: one task per unit of work (an sb3 trial, or a vectorised cell or chunk
of its seeds, ``execute.work_units``), one CPU each, retried on failure.

Every task runs the same ``execute.execute_unit`` as the local pool and writes into the same
store layout, so ``report`` and resume work unchanged. The run folder must be reachable at the
same path from every node (a shared or cluster file system) when ``address`` points at a
multi-node cluster; on one machine any folder works.

Install with the ``ray`` extra (``pip install -c constraints.txt ".[ray]"``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.config import TrialConfig
from pgbaselines.run.execute import execute_unit
from pgbaselines.run.failures import split_outcome

MAX_RETRIES = 2  # a worker that dies (node loss, OOM kill) is retried; the trial restarts from scratch


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "--backend ray needs Ray: pip install -c constraints.txt \".[ray]\" (or choose --backend local)"
        ) from None
    return ray


def ensure_ray(address: str | None, num_cpus: int | None = None) -> Any:
    """Connect to ``address`` (a running cluster) or start a local Ray instance."""
    ray = import_ray()
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address:
            kwargs["address"] = address
        elif num_cpus:
            kwargs["num_cpus"] = num_cpus
        ray.init(**kwargs)
    return ray


def run_on_ray(
    units: list[list[TrialConfig]],
    run_dir: Path,
    address: str | None,
    on_start: Callable[[TrialConfig], None],
    on_done: Callable[[TrialConfig, dict[str, Any] | None, str | None], None],
    num_cpus: int | None = None,
) -> None:
    ray = ensure_ray(address, num_cpus)

    remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(execute_unit)
    refs = {}
    for unit in units:
        refs[remote.remote([t.to_dict() for t in unit], str(Path(run_dir).resolve()))] = unit
        for trial in unit:
            on_start(trial)
    while refs:
        done, _ = ray.wait(list(refs), num_returns=1)
        for ref in done:
            unit = refs.pop(ref)
            try:
                results = ray.get(ref)
            except ray.exceptions.RayError as err:
                cause = getattr(err, "cause", None) or err
                error = f"{type(cause).__name__}: {str(cause).splitlines()[0] if str(cause) else ''}"
                for trial in unit:
                    on_done(trial, None, error)
            else:
                for trial, outcome in zip(unit, results, strict=True):
                    on_done(trial, *split_outcome(outcome))
