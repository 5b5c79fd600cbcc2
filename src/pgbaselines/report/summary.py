"""A console summary of a run folder: mean final rates per env × baseline (rich table).

This is the CLI's fallback when the report package cannot be imported (e.g. rliable, arch or
matplotlib broken in an environment — rliable's arch < 8 fails under pandas 3, hence the pandas
pin in pyproject.toml), so it depends on nothing but the run store and rich: plain means over the
complete trials, no confidence intervals.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from pgbaselines.envs.outcomes import EPISODE_OUTCOMES
from pgbaselines.report.numbers import fmt

RATE_KEYS = tuple(o.rate_column for o in EPISODE_OUTCOMES)


def _results(run_dir: Path) -> list[dict[str, Any]]:
    """result.json of every complete trial (the runner's definition: the file exists)."""
    out = []
    for path in sorted(Path(run_dir).glob("*/*/seed-*/result.json")):
        try:
            out.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError):
            continue
    return out


def _mean(values: list[float]) -> float:
    finite = [v for v in values if isinstance(v, int | float) and not math.isnan(v)]
    return sum(finite) / len(finite) if finite else math.nan


def summary_rows(run_dir: Path) -> list[dict[str, Any]]:
    """One row per env × baseline (sorted by env, then baseline): trials, mean final eval rates and return."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for result in _results(run_dir):
        groups[(str(result.get("env_id")), str(result.get("baseline")))].append(result)
    rows = []
    for (env, baseline), results in sorted(groups.items()):
        row: dict[str, Any] = {"env": env, "baseline": baseline, "trials": len(results)}
        for key in (*RATE_KEYS, "return"):
            row[key] = _mean([r.get(key, math.nan) for r in results])
        rows.append(row)
    return rows


def print_summary(run_dir: Path, console: Console) -> None:
    """Print the mean final evaluation rates of each env × baseline of ``run_dir``."""
    rows = summary_rows(run_dir)
    if not rows:
        console.print(f"{run_dir}: no complete trials (no result.json) yet")
        return
    table = Table(title=f"{Path(run_dir).name}: mean final evaluation over complete trials")
    for name in ("env", "baseline", "trials", "success", "trap", "collision", "timeout", "return"):
        table.add_column(name, justify="left" if name in ("env", "baseline") else "right")
    for row in rows:
        cells = [f"{row[k]:.2f}" if not math.isnan(row[k]) else "–" for k in RATE_KEYS]
        ret = fmt(row["return"], "final_return")
        table.add_row(row["env"], row["baseline"], str(row["trials"]), *cells, ret)
    console.print(table)
