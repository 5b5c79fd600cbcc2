"""``pgbaselines run EXPERIMENT --until-decided``: the command line's side of
``pgbaselines.run.until_decided`` (its messages and exit codes, as ``run``'s)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from pgbaselines.core.config_tools import ConfigError

UNTIL_DECIDED_HELP = ("Add seeds in rounds until every claim and comparison is decided (anytime-valid confidence "
                      "sequences; every look in RUN/looks.json; README, Until decided).")
DEFAULT_MAX_SEEDS, DEFAULT_ROUND = 300, 10
MAX_SEEDS_HELP = f"--until-decided: the cap of seeds per cell (default {DEFAULT_MAX_SEEDS})."
ROUND_HELP = f"--until-decided: seeds added per arm and round (default {DEFAULT_ROUND})."


def until_decided_command(exp: Any, run_dir: Path, until_decided: bool, max_seeds: int | None, round_size: int | None,
                          stop_after: str | None, write_report: Callable[[Path, None], None] | bool,
                          **runner: Any) -> None:
    """Run ``exp`` until decided into ``run_dir``; print what was done; exit 1 on failed trials, 3
    when ``stop_after`` left trials (a rerun resumes)."""
    from pgbaselines.run.deadline import parse_duration
    from pgbaselines.run.until_decided import run_until_decided  # lazy: torch and stable-baselines3

    if not until_decided:
        raise ConfigError("--max-seeds and --round belong to --until-decided; add it, or leave them out")
    budget = None if stop_after is None else parse_duration(stop_after)
    done = run_until_decided(exp, run_dir, DEFAULT_MAX_SEEDS if max_seeds is None else max_seeds,
                             DEFAULT_ROUND if round_size is None else round_size, stop_after=budget,
                             command=["pgbaselines", *sys.argv[1:]], **runner)
    print(f"{done.trials_run} trial(s) run, {done.skipped} already complete, {len(done.failed)} failed in "
          f"{done.wall_seconds:.0f} s; {len(done.looks)} look(s) in {run_dir / 'looks.json'}"
          + ("; every claim and comparison is decided or at the cap" if done.finished else ""), file=sys.stderr)
    for folder, error in done.failed:
        print(f"failed: {folder}: {error} (see error.txt there)", file=sys.stderr)
    if done.left:
        print(f"stopped: --stop-after {stop_after} had passed with {done.left} trial(s) not started; "
              "rerun the same command to resume", file=sys.stderr)
    if callable(write_report):
        write_report(run_dir, None)
    if done.failed:
        raise typer.Exit(1)
    if done.left:
        raise typer.Exit(3)
