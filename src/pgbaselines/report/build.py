"""``write_report(run_dir, out)``: a run folder → trials.csv, cell_curves.csv.gz, summary.csv,
diagnostics.csv, variance.csv (the control variates' Var(A)/Var(Â) by third), task_checks.csv
(initial-policy outcome rates, V_oc acceptance), report.md, figures.

Headline numbers (tables, claims, figures) use only the seeds that count: a seed the experiment
excludes (``[[excluded_seeds]]``, or a tuning seed) is listed in trials.csv with ``counted`` false
and named in report.md, never averaged in. The report keeps per-cell summaries of the series, not
every trial's, so it stays small however many seeds the grid has (``cell_curves``).

Deterministic by construction: rows are in grid order (env, baseline, seed as in the
experiment), floats are written in Python's shortest round-trip form, intervals use a fixed
bootstrap seed, PNGs carry no software or time metadata, and the report is built in a new folder
beside the old one (swapped in when complete) so a figure that can no longer be drawn does not
linger. Regenerating from the same run folder therefore rewrites identical bytes.
"""

from __future__ import annotations

import gzip
import io
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd

from pgbaselines.core.atomic_io import make_folder, replaced_folder
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs import task_spec_of
from pgbaselines.report.analysis import CellSummary, aggregate_success, summarize, summary_frame
from pgbaselines.report.cell_curves import CELL_CURVES_FILE, FLOAT_FORMAT, cell_curves
from pgbaselines.report.claims import check_claims, claimed_rates, claimed_returns
from pgbaselines.report.diagnostics import diagnostics_frame, own_diagnostics
from pgbaselines.report.figures import (
    FigureResult,
    advantage_percentile_figure,
    gradient_variance,
    learning_curves,
    outcome_bars,
    value_gap_figure,
)
from pgbaselines.report.load import RunData, curves_frame, load_run, trials_frame
from pgbaselines.report.markdown import render
from pgbaselines.report.sequential_report import looks_of, sequential_lines, with_rounds
from pgbaselines.report.stats import DEFAULT_SEED, PUBLICATION_REPS
from pgbaselines.report.style import FIGURES_DIR, palette
from pgbaselines.report.task_checks import acceptance_rows, probe_rows, task_check_lines, task_checks_frame
from pgbaselines.report.tuning import variant_sections
from pgbaselines.report.variance import variance_frame
from pgbaselines.run.config import BOOTSTRAP_REPS_KEY, BOOTSTRAP_REPS_RANGE
from pgbaselines.run.store import atomic_write_bytes, atomic_write_text


def write_frame(frame: pd.DataFrame, path: Path, float_format: str | None = None) -> None:
    """CSV with "\\n" line ends, empty cells for missing values, round-trip floats (or
    ``float_format``); atomic. A ``.gz`` path is gzip-compressed with no timestamp (same bytes on
    regeneration); pandas reads it directly (``pd.read_csv("curves.csv.gz")``)."""
    buffer = io.StringIO()
    frame.to_csv(buffer, index=False, lineterminator="\n", na_rep="", float_format=float_format)
    if path.suffix == ".gz":
        atomic_write_bytes(path, gzip.compress(buffer.getvalue().encode(), compresslevel=9, mtime=0))
    else:
        atomic_write_text(path, buffer.getvalue())


def has_trap(env: str, trials: pd.DataFrame) -> bool:
    """Whether the env has a trap region: from its TaskSpec when the env package knows it, else
    from the data (a trap rate > 0 anywhere)."""
    spec = task_spec_of(env)
    if spec is not None:
        return spec.trap is not None
    rows = trials[trials["env"] == env]
    return bool(len(rows) and (rows["trap_rate"].fillna(0) > 0).any())


def _safe(draw: Callable[[], FigureResult], key: str, env: str, title: str) -> FigureResult:
    """Draw a figure; an unexpected error becomes a skipped figure whose reason names it (the
    report is still written, and says what went wrong)."""
    try:
        return draw()
    except Exception as err:
        return FigureResult(key, env, title, skipped=f"drawing failed: {type(err).__name__}: {err}")


def draw_figures(
    run: RunData, cells: list[CellSummary], trials: pd.DataFrame, fig_dir: Path, maps: bool = True
) -> list[FigureResult]:
    """Every figure of every env, in report order (drawn or skipped with the reason)."""
    colors = palette(run.baselines)
    points = claimed_rates(run)
    returns = claimed_returns(run)
    out = []
    for env in run.envs:
        out.append(_safe(lambda env=env: learning_curves(run, env, fig_dir, colors, returns.get(env)), "curves", env,
                         "Learning curves"))
        out.append(_safe(
            lambda env=env: outcome_bars(cells, env, fig_dir, colors, has_trap(env, trials), points.get(env)),
            "outcomes", env, "Final outcome rates"))
        out.append(_safe(lambda env=env: advantage_percentile_figure(run, env, fig_dir, colors), "advantage", env,
                         "Advantage spread"))
        out.append(_safe(lambda env=env: gradient_variance(run, env, fig_dir, colors), "pg_variance", env,
                         "Policy-gradient variance"))
        out.append(_safe(lambda env=env: value_gap_figure(run, env, fig_dir, colors), "value_gap", env,
                         "Value against return before each outcome"))
        if maps:
            from pgbaselines.report.figures_maps import baseline_figures, trajectories

            out += baseline_figures(run, env, fig_dir)
            out.append(_safe(lambda env=env: trajectories(run, env, fig_dir, colors), "trajectories", env,
                             "Trajectories of the final policies"))
    return out


def bootstrap_reps_of(document: dict) -> int:
    """The experiment's ``bootstrap_reps``, else 50,000; a hand-edited value outside its range
    (1e12 replicates would ask for terabytes) is the one-line error the experiment file gives."""
    value = document.get(BOOTSTRAP_REPS_KEY, PUBLICATION_REPS)
    low, high = BOOTSTRAP_REPS_RANGE
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ConfigError(f"{BOOTSTRAP_REPS_KEY} must be an integer in [{low}, {high}], got {value!r}")
    return value


def write_report(
    run_dir: Path, out: Path | None = None, reps: int | None = None, seed: int = DEFAULT_SEED, maps: bool = True,
) -> Path:
    """Write the report of ``run_dir`` into ``out`` (default ``RUN_DIR/report``) and return the
    path of report.md. ``reps`` bootstrap replicates per interval (default: the experiment's
    ``bootstrap_reps``, 50,000 for publication; tests pass fewer); ``maps=False`` leaves out the
    figures that load models or build V_oc."""
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / "report"
    run = load_run(run_dir)
    if reps is None:
        reps = bootstrap_reps_of(run.document)
    # built beside the old report and swapped in only when complete: an interrupted or failed
    # report leaves the previous one whole, and no old figure outlives its redraw
    with replaced_folder(out, marker="report.md") as new:
        _write_into(run, new, reps, seed, maps)
    return out / "report.md"


def _write_into(run: Any, out: Path, reps: int, seed: int, maps: bool) -> None:
    fig_dir = make_folder(out / FIGURES_DIR)
    record, problem = looks_of(run)  # run --until-decided's looks, if any
    every = with_rounds(trials_frame(run), run, record)
    write_frame(every.astype({"steps_to_80pct_success": "Int64"}) if len(every) else every, out / "trials.csv")
    trials = every[every["counted"].astype(bool)] if len(every) else every  # the seeds that count
    # the series summarised per cell (size independent of the seeds); every trial's series, every
    # digit, stays in the run folder
    write_frame(cell_curves(curves_frame(run)), out / CELL_CURVES_FILE, float_format=FLOAT_FORMAT)
    cells = summarize(run, trials, reps=reps, seed=seed)
    write_frame(summary_frame(cells), out / "summary.csv")
    own = own_diagnostics(run)
    diagnostics = diagnostics_frame(run, own)
    write_frame(diagnostics, out / "diagnostics.csv")
    variance = variance_frame(run, own)
    write_frame(variance, out / "variance.csv")
    aggregates = aggregate_success(run, trials, reps=reps, seed=seed)
    checks = check_claims(run, trials, reps=reps, seed=seed)
    figures = draw_figures(run, cells, trials, fig_dir, maps=maps)
    trial_seconds = float(every["wall_seconds"].sum()) if len(every) else math.nan  # compute, excluded seeds too
    probes = probe_rows(run) if maps else []  # builds the untrained models, like the map figures
    accepted = acceptance_rows(run)
    write_frame(task_checks_frame(probes, accepted), out / "task_checks.csv")
    text = render(run, cells, aggregates, checks, figures, reps, seed, trial_seconds,
                  extra=task_check_lines(run, probes, accepted), diagnostics=diagnostics,
                  own_diagnostics=own, variance=variance)
    text += variant_sections(run, cells, out, reps=reps, seed=seed)  # [sweep] and tuned.toml's [tuned]
    text += "".join(line + "\n" for line in sequential_lines(run, record, problem, out))
    atomic_write_text(out / "report.md", text)
