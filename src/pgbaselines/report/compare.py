"""``pgbaselines compare A B [C …]``: run folders or reports side by side, cell by cell, as distributions.

Each folder is a run folder (``experiment.toml``: read as the report reads it, seeds that count
only) or a report folder (``trials.csv`` and ``cell_curves.csv.gz``, or an older report's
per-trial ``curves.csv.gz``). The first folder is the reference; for every (env, baseline) cell
it shares with another folder, and for each final metric (deterministic-evaluation return and
success rate after the last iteration):

- n, mean and std per side;
- the difference of means side − reference with its 95 % percentile-bootstrap interval (each side
  resampled with replacement, ``BOOTSTRAP_REPS`` replicates, seeded: the output is a function of
  the inputs);
- P(side > reference) over pairs of seeds with rliable's bootstrap interval;
- Welch's t-test and the Mann–Whitney U test (two-sided, scipy), which do not assume the sides are
  paired: seeds of different runs, engines or commits are independent draws (a refactor changes
  float order and these tasks amplify it, see ``docs/engine.md``).

``paired=True`` also sets each seed against the same seed of the reference — only where they are
the same trial: both folders must be run folders, made at one and the same clean code revision,
and every shared (env, baseline, seed) must have the same config digest; otherwise the
comparison refuses (``ConfigError``) and writes nothing.

It writes ``compare.csv``, ``compare.md`` and one figure per cell: the evaluation curves of every
side (mean over seeds with a mean ± 1.96 · std / √n band, from the per-cell curves). Nothing in
the compared folders is changed.
"""

from __future__ import annotations

import os
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from pgbaselines.core.atomic_io import atomic_write_text, make_folder, replaced_folder
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.core.limits import MAX_CSV_BYTES, MAX_CSV_COLUMNS, MAX_CSV_ROWS
from pgbaselines.report.cell_curves import CELL_CURVES_FILE, cell_curves, cell_series
from pgbaselines.report.cell_curves import COLUMNS as CELL_COLUMNS
from pgbaselines.report.numbers import significant
from pgbaselines.report.stats import probability_of_improvement
from pgbaselines.report.style import EXTRA_COLORS, FIGURES_DIR, new_figure, save_figure, style_axes
from pgbaselines.run.portable import portable_path
from pgbaselines.run.store import git_revision

BOOTSTRAP_REPS = 10_000
SEED = 0
METRICS = {"final_return": "final return", "success_rate": "success rate"}
CURVES = {"eval/return": "evaluation return", "eval/success_rate": "evaluation success rate"}
SIDE_COLORS = ("#7f7f7f", "#1f77b4", *EXTRA_COLORS)
_TRIAL_COLUMNS = ("env", "baseline", "seed", *METRICS)
_READ_ERRORS = (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError, EOFError, zlib.error)


@dataclass(frozen=True)
class Side:
    label: str
    folder: Path
    trials: pd.DataFrame  # the trials that count
    curves: pd.DataFrame | None  # per-cell curves (cell_curves.COLUMNS)
    # run folders only: (env, baseline, seed) → config digest, and the code revision(s) that ran it
    digests: dict[tuple[str, str, int], str] = field(default_factory=dict)
    revisions: tuple[str, ...] = ()

    @property
    def is_run(self) -> bool:
        return bool(self.revisions)


def read_csv(path: Path, what: str, **kwargs: Any) -> pd.DataFrame:
    """A CSV of a report folder within the size limits of ``core.limits``, or one ``ConfigError``
    line naming the file (a report folder is hand-copied input like any other)."""
    try:
        if not path.is_file() or path.stat().st_size > MAX_CSV_BYTES:
            raise ConfigError(f"{path}: not a {what} file of at most {MAX_CSV_BYTES // 2**20} MiB")
        frame = pd.read_csv(path, nrows=MAX_CSV_ROWS + 1, **kwargs)
    except _READ_ERRORS as err:
        raise ConfigError(f"{path}: not a readable {what} ({type(err).__name__})") from None
    if len(frame) > MAX_CSV_ROWS or len(frame.columns) > MAX_CSV_COLUMNS:
        raise ConfigError(f"{path}: more than {MAX_CSV_ROWS:,} rows or {MAX_CSV_COLUMNS:,} columns; "
                          "is it the right file?")
    return frame


def _checked_curves(frame: pd.DataFrame, path: Path) -> pd.DataFrame:
    """A report's per-cell curves with the columns ``cell_curves`` writes; numbers that are not
    numbers become NaN (never drawn), text keys stay text."""
    missing = [c for c in CELL_COLUMNS if c not in frame.columns]
    if missing:
        raise ConfigError(f"{path}: lacks column(s) {', '.join(missing)}; a report's {CELL_CURVES_FILE} has "
                          f"{', '.join(CELL_COLUMNS)}")
    frame = frame.copy()
    for column in CELL_COLUMNS:
        if column not in ("env", "baseline", "series"):
            frame[column] = pd.to_numeric(frame[column], errors="coerce")
    frame = frame[frame["iteration"].notna() & frame["n"].gt(0)]
    for column in ("env", "baseline", "series"):
        frame[column] = frame[column].astype(str)
    return frame


def _run_side(folder: Path, label: str) -> Side:
    from pgbaselines.report.load import curves_frame, load_run, trials_frame

    run = load_run(folder)
    trials = trials_frame(run)
    trials = trials[trials["counted"].astype(bool)] if len(trials) else trials
    digests = {(t.env_id, t.baseline, t.seed): str((t.result or {}).get("digest")) for t in run.complete_trials()}
    revisions = tuple(dict.fromkeys(str(i.get("git_revision", "unknown")) for i in run.run_info["invocations"]))
    return Side(label, folder, trials, cell_curves(curves_frame(run)), digests, revisions or ("unknown",))


def _checked_trials(trials: pd.DataFrame, path: Path) -> pd.DataFrame:
    """A report's trials with numeric seeds and metrics, each cell checked: a hand-edited row
    (a seed that is not an integer, a rate outside [0, 1], a return that is text or infinite) is a
    ``ConfigError`` naming the file, line and value, never a row dropped or a mean of 3.5."""
    for column in ("seed", *METRICS):
        raw = trials[column]
        values = pd.to_numeric(raw, errors="coerce")
        if column == "seed":
            bad = values.isna() | (values % 1 != 0) | (values < 0) | (values >= 2**32)
            valid = "an integer in [0, 2**32)"
        elif column.endswith("_rate"):
            bad = (raw.notna() & values.isna()) | (values.notna() & ~values.between(0.0, 1.0))
            valid = "a fraction in [0, 1] or empty"
        else:
            bad = (raw.notna() & values.isna()) | values.isin([np.inf, -np.inf])
            valid = "a finite number or empty"
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            value = raw.iloc[row]
            shown = repr(value) if isinstance(value, str) else f"{float(value):g}"
            raise ConfigError(f"{path} line {row + 2}: {column} {shown} is not {valid}")
        trials[column] = values
    return trials.astype({"seed": int})


def _report_side(folder: Path, label: str) -> Side:
    trials_path = folder / "trials.csv"
    if not trials_path.is_file():
        raise ConfigError(f"{folder}: neither a run folder (experiment.toml) nor a report folder (trials.csv)")
    trials = read_csv(trials_path, "CSV")
    missing = [c for c in _TRIAL_COLUMNS if c not in trials.columns]
    if missing:
        raise ConfigError(f"{trials_path}: lacks column(s) {', '.join(missing)}; a report's trials.csv has them")
    if "counted" in trials.columns:
        trials = trials[trials["counted"].astype(str).str.lower() == "true"]
    trials = _checked_trials(trials.copy(), trials_path)
    for column in ("env", "baseline"):
        trials[column] = trials[column].astype(str)
    curves = None
    if (folder / CELL_CURVES_FILE).exists():
        curves = _checked_curves(read_csv(folder / CELL_CURVES_FILE, "gzip CSV"), folder / CELL_CURVES_FILE)
    elif (folder / "curves.csv.gz").is_file():  # an older report: every trial's series
        wide = read_csv(folder / "curves.csv.gz", "gzip CSV",
                         usecols=lambda c: c in {"env", "baseline", "seed", "iteration", "timesteps", *CURVES})
        lacking = [c for c in ("env", "baseline", "seed", *CURVES) if c not in wide]
        if lacking:
            raise ConfigError(f"{folder / 'curves.csv.gz'}: lacks column(s) {', '.join(lacking)}")
        if "iteration" not in wide:
            wide["iteration"] = wide.groupby(["env", "baseline", "seed"]).cumcount() + 1
        curves = cell_curves(wide)
    return Side(label, folder, trials, curves)


def read_side(folder: Path, label: str) -> Side:
    return _run_side(folder, label) if (folder / "experiment.toml").is_file() else _report_side(folder, label)


def bootstrap_difference(a: np.ndarray, b: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """95 % percentile interval of mean(b*) − mean(a*) over independent resamples of each side."""
    ia = rng.integers(0, len(a), size=(BOOTSTRAP_REPS, len(a)))
    ib = rng.integers(0, len(b), size=(BOOTSTRAP_REPS, len(b)))
    diffs = b[ib].mean(axis=1) - a[ia].mean(axis=1)
    low, high = np.percentile(diffs, [2.5, 97.5])
    return float(low), float(high)


def _values(side: Side, env: str, baseline: str, metric: str) -> pd.Series:
    rows = side.trials[(side.trials.env == env) & (side.trials.baseline == baseline)]
    return rows.set_index("seed")[metric].dropna().astype(float).sort_index()


def check_pairable(ref: Side, other: Side) -> list[tuple[str, str, int]]:
    """The trials ``ref`` and ``other`` share, after checking they are the same trials; raises
    ``ConfigError`` naming the first reason they are not."""
    for side in (ref, other):
        if not side.is_run:
            raise ConfigError(f"--paired: {side.folder} is a report folder; pairing needs run folders (their config "
                              "digests and code revisions)")
        if len(side.revisions) != 1 or side.revisions[0].endswith("-dirty") or side.revisions[0] == "unknown":
            raise ConfigError(f"--paired: {side.folder} was run at code revision(s) {', '.join(side.revisions)}; "
                              "pairing needs one clean revision per folder")
    if ref.revisions != other.revisions:
        raise ConfigError(f"--paired: {ref.folder} and {other.folder} ran different code ({ref.revisions[0][:12]} vs "
                          f"{other.revisions[0][:12]}); their seeds are independent draws, compare them unpaired")
    shared = sorted(set(ref.digests) & set(other.digests))
    for key in shared:
        if ref.digests[key] != other.digests[key]:
            env, baseline, seed = key
            raise ConfigError(f"--paired: {env} {baseline} seed {seed} has config digest {ref.digests[key][:12]} in "
                              f"{ref.folder} but {other.digests[key][:12]} in {other.folder}; not the same trial")
    return shared


def compare_rows(ref: Side, other: Side) -> list[dict[str, Any]]:
    """One row per (env, baseline, metric) present on both sides with ≥ 2 trials each."""
    cells_a = {k for k, _ in ref.trials.groupby(["env", "baseline"])}
    cells_b = {k for k, _ in other.trials.groupby(["env", "baseline"])}
    rows = []
    for env, baseline in sorted(cells_a & cells_b):
        for metric in METRICS:
            xa = _values(ref, env, baseline, metric).to_numpy()
            xb = _values(other, env, baseline, metric).to_numpy()
            if len(xa) < 2 or len(xb) < 2:
                continue
            rng = np.random.default_rng(SEED)  # common random numbers: a row does not depend on the others
            low, high = bootstrap_difference(xa, xb, rng)
            poi = probability_of_improvement(xb, xa, reps=BOOTSTRAP_REPS, seed=SEED)
            with warnings.catch_warnings():  # identical sides (a rerun of the same trials): p is NaN, said so
                warnings.simplefilter("ignore", RuntimeWarning)
                welch = stats.ttest_ind(xb, xa, equal_var=False)
                mwu = stats.mannwhitneyu(xb, xa, alternative="two-sided")
            rows.append({
                "env": env, "baseline": baseline, "metric": metric, "reference": ref.label, "side": other.label,
                "n_reference": len(xa), "n_side": len(xb), "mean_reference": float(xa.mean()),
                "mean_side": float(xb.mean()), "std_reference": float(xa.std(ddof=1)),
                "std_side": float(xb.std(ddof=1)),
                "difference": float(xb.mean() - xa.mean()), "ci_low": low, "ci_high": high,
                "poi": poi.value, "poi_ci_low": poi.low, "poi_ci_high": poi.high,
                # two constant sides: Welch's t is ±inf and scipy's p 0 whatever n is; no test, "–"
                "welch_p": float(welch.pvalue) if np.isfinite(welch.statistic) else float("nan"),
                "mannwhitney_p": float(mwu.pvalue),
            })
    return rows


def paired_rows(ref: Side, other: Side, shared: list[tuple[str, str, int]]) -> list[dict[str, Any]]:
    """Per cell and metric: the same trials in both folders, seed by seed."""
    rows = []
    for env, baseline in dict.fromkeys((e, b) for e, b, _ in shared):
        for metric in METRICS:
            a, b = _values(ref, env, baseline, metric), _values(other, env, baseline, metric)
            seeds = sorted(set(a.index) & set(b.index))
            if not seeds:
                continue
            d = b.loc[seeds].to_numpy() - a.loc[seeds].to_numpy()
            rows.append({"env": env, "baseline": baseline, "metric": metric, "side": other.label,
                         "paired_seeds": len(seeds), "identical": int(np.sum(d == 0)),
                         "max_abs_difference": float(np.max(np.abs(d)))})
    return rows


def draw_cell(sides: list[Side], env: str, baseline: str, path: Path) -> Path | None:
    fig = new_figure(9.0, 3.4)
    axes = fig.subplots(1, len(CURVES))
    drawn = False
    for ax, (column, title) in zip(axes, CURVES.items(), strict=True):
        for side, colour in zip(sides, SIDE_COLORS, strict=False):
            if side.curves is None:
                continue
            c = cell_series(side.curves, env, baseline, column)
            if c.empty:
                continue
            half = 1.96 * c["std"].fillna(0.0) / np.sqrt(c["n"])
            n = int(c["n"].max())
            ax.plot(c["timesteps"], c["mean"], color=colour, label=f"{side.label} (n={n})")
            ax.fill_between(c["timesteps"], c["mean"] - half, c["mean"] + half, color=colour, alpha=0.2, linewidth=0)
            drawn = True
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("env steps", fontsize=9)
        style_axes(ax)
    if not drawn:
        return None
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{env.removeprefix('pgbaselines/')} · {baseline}: mean over seeds ± 1.96 std/√n", fontsize=10)
    return save_figure(fig, path)


def write_comparison(folders: list[Path], out: Path, labels: list[str], paired: bool = False) -> Path:
    """Compare ``folders`` (the first is the reference) into ``out``; returns ``out / "compare.md"``."""
    if len(folders) < 2 or len(labels) != len(folders):
        raise ConfigError(f"give at least two folders and one label per folder, got {len(folders)} folder(s) and "
                          f"{len(labels)} label(s)")
    check_labels(labels)
    check_out(folders, out)
    sides = [read_side(f, label) for f, label in zip(folders, labels, strict=True)]
    for folder in (out, out / FIGURES_DIR):  # written only into plain folders, never through a link
        if folder.is_symlink():
            raise ConfigError(f"{folder} is a symbolic link; the comparison writes only into plain folders")
    ref = sides[0]
    pairs = {s.label: check_pairable(ref, s) for s in sides[1:]} if paired else {}
    rows = [r for s in sides[1:] for r in compare_rows(ref, s)]
    if not rows:
        counts = "; ".join(f"{side.folder}: {len(side.trials)} trial(s)" for side in sides)
        raise ConfigError(f"{folders[0]} shares no (env, baseline) cell with ≥ 2 trials on each side with any other "
                          f"({counts})")
    # the folders as a reader elsewhere can find them: repository-relative, else from ``out`` (OUT)
    shown = {s.label: portable_path(os.path.abspath(s.folder), Path(out), "OUT") for s in sides}
    # built beside ``out`` and swapped in whole: an interrupted comparison leaves the earlier one as it
    # was, and a folder that is not an earlier comparison (no compare.md) is refused, never mixed into
    with replaced_folder(out, marker="compare.md") as new:
        _write_into(new, sides, rows, pairs, paired, shown)
    return out / "compare.md"


def check_labels(labels: list[str]) -> None:
    """Distinct labels, each printable text on one line without '|' (a label is a table cell and a
    legend entry)."""
    if len(set(labels)) != len(labels):
        raise ConfigError(f"labels must differ, got {', '.join(labels)}")
    bad = [label for label in labels if not label.strip() or not label.isprintable() or "|" in label]
    if bad:
        raise ConfigError(f"label {bad[0]!r} is not valid; give printable text on one line, without '|'")


def check_out(folders: list[Path], out: Path, example: str = "compare/") -> None:
    """``out`` may be none of the compared folders, lie inside one (nothing in them is changed) or
    hold one (it is replaced whole)."""
    target = Path(out).resolve()
    for folder in folders:
        source = Path(folder).resolve()
        if target == source or target.is_relative_to(source) or source.is_relative_to(target):
            raise ConfigError(f"--out {out} must not be one of the compared folders, lie inside one or hold one "
                              f"({folder}); give a folder of its own, e.g. {example}")


def _write_into(out: Path, sides: list[Side], rows: list[dict[str, Any]], pairs: dict[str, Any],
                paired: bool, shown: dict[str, str]) -> None:
    ref = sides[0]
    make_folder(out / FIGURES_DIR)
    atomic_write_text(out / "compare.csv", pd.DataFrame(rows).to_csv(index=False, float_format="%.6g"))
    lines = [f"# {', '.join(s.label for s in sides[1:])} against {ref.label}", ""]
    kinds = {s.label: "run folder, code " + ", ".join(s.revisions) if s.is_run else "report" for s in sides}
    lines += [f"- {s.label}: `{shown[s.label]}` ({kinds[s.label]}; {len(s.trials)} trials that count)" for s in sides]
    if any(v.startswith("OUT") for v in shown.values()):
        lines.append("- `OUT`: this comparison's folder")
    lines += [f"- written by `pgbaselines compare` at git revision `{git_revision()}`",
              f"- difference = mean side − mean {ref.label}, 95 % percentile bootstrap of independent resamples "
              f"({BOOTSTRAP_REPS} replicates); P(side > {ref.label}) over pairs of seeds with rliable's bootstrap "
              "interval; p-values of Welch's t-test and the Mann–Whitney U test, two-sided. "
              + ("Seeds are paired below only where they are the same trial (same code, same config digest)."
                 if paired else "Seeds are not paired across folders."), ""]
    header = ["env", "baseline", "metric", "side", f"{ref.label} mean ± std (n)", "side mean ± std (n)",
              "difference [95 % CI]", f"P(side > {ref.label}) [95 % CI]", "Welch p", "Mann–Whitney p"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        lines.append("| " + " | ".join([
            r["env"].removeprefix("pgbaselines/"), r["baseline"], METRICS[r["metric"]], r["side"],
            f"{significant(r['mean_reference'])} ± {significant(r['std_reference'])} ({r['n_reference']})",
            f"{significant(r['mean_side'])} ± {significant(r['std_side'])} ({r['n_side']})",
            f"{significant(r['difference'])} [{significant(r['ci_low'])}, {significant(r['ci_high'])}]",
            f"{r['poi']:.2f} [{r['poi_ci_low']:.2f}, {r['poi_ci_high']:.2f}]",
            significant(r["welch_p"]), significant(r["mannwhitney_p"])]) + " |")
    if paired:
        paired_table = [r for s in sides[1:] for r in paired_rows(ref, s, pairs[s.label])]
        lines += ["", "## The same trials, seed by seed", "",
                  "| env | baseline | metric | side | paired seeds | identical | max |difference| |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['env'].removeprefix('pgbaselines/')} | {r['baseline']} | {METRICS[r['metric']]} | "
                  f"{r['side']} | {r['paired_seeds']} | {r['identical']} | {significant(r['max_abs_difference'])} |"
                  for r in paired_table]
    lines += ["", "## Learning curves", ""]
    for env, baseline in dict.fromkeys((r["env"], r["baseline"]) for r in rows):
        name = f"compare_{env.removeprefix('pgbaselines/')}_{baseline}.png".replace("/", "_")
        if draw_cell(sides, env, baseline, out / FIGURES_DIR / name) is not None:
            lines += [f"![{env} {baseline}]({FIGURES_DIR}/{name})", ""]
    atomic_write_text(out / "compare.md", "\n".join(lines) + "\n")
