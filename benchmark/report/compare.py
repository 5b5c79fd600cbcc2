"""``pgbaselines compare A B``: two reports' trials set side by side, cell by cell, as distributions.

A and B are report folders (what ``pgbaselines report`` writes: ``trials.csv`` and
``curves.csv.gz``). For every (env, baseline) cell present in both, and for each final metric
(deterministic-evaluation return and success rate after the last iteration):

- n, mean and std per side;
- the difference of means B − A with its 95 % percentile-bootstrap interval (each side resampled
  with replacement, ``BOOTSTRAP_REPS`` replicates, seeded: the output is a function of the inputs);
- Welch's t-test and the Mann–Whitney U test (two-sided, scipy), which do not assume the two
  sides are paired: seeds of different runs, engines or commits are independent draws (a seed
  number does not pair trials across code versions, see ``docs/engine.md``).

It writes ``compare.csv``, ``compare.md`` and one figure per cell: the evaluation curves (mean
over seeds with a 95 % bootstrap band) of both sides against env steps. Nothing in A or B is
changed.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from pgbaselines.envs.atomic_io import atomic_write_text, make_folder
from pgbaselines.envs.config_tools import ConfigError
from pgbaselines.report.style import FIGURES_DIR, new_figure, save_figure, style_axes
from pgbaselines.run.store import git_revision

BOOTSTRAP_REPS = 10_000
SEED = 0
METRICS = {"final_return": "final return", "success_rate": "success rate"}
CURVES = {"eval/return": "evaluation return", "eval/success_rate": "evaluation success rate"}
_TRIAL_COLUMNS = ("env", "baseline", "seed", *METRICS)


@dataclass(frozen=True)
class Side:
    label: str
    folder: Path
    trials: pd.DataFrame
    curves: pd.DataFrame | None


def _read_side(folder: Path, label: str) -> Side:
    trials_path = folder / "trials.csv"
    if not trials_path.is_file():
        raise ConfigError(f"{folder}: no trials.csv; give a report folder (written by `pgbaselines report`)")
    try:
        trials = pd.read_csv(trials_path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as err:
        raise ConfigError(f"{trials_path}: not a readable CSV ({type(err).__name__})") from None
    missing = [c for c in _TRIAL_COLUMNS if c not in trials.columns]
    if missing:
        raise ConfigError(f"{trials_path}: lacks column(s) {', '.join(missing)}; a report's trials.csv has them")
    for column in METRICS:
        trials[column] = pd.to_numeric(trials[column], errors="coerce")
    curves = None
    curves_path = folder / "curves.csv.gz"
    if curves_path.is_file():
        try:
            curves = pd.read_csv(curves_path, usecols=lambda c: c in {"env", "baseline", "seed", "timesteps", *CURVES})
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError, EOFError,
                zlib.error) as err:
            raise ConfigError(f"{curves_path}: not a readable gzip CSV ({type(err).__name__})") from None
    return Side(label, folder, trials, curves)


def _bootstrap_difference(a: np.ndarray, b: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """95 % percentile interval of mean(b*) − mean(a*) over independent resamples of each side."""
    ia = rng.integers(0, len(a), size=(BOOTSTRAP_REPS, len(a)))
    ib = rng.integers(0, len(b), size=(BOOTSTRAP_REPS, len(b)))
    diffs = b[ib].mean(axis=1) - a[ia].mean(axis=1)
    low, high = np.percentile(diffs, [2.5, 97.5])
    return float(low), float(high)


def compare_rows(a: Side, b: Side) -> list[dict[str, Any]]:
    """One row per (env, baseline, metric) present on both sides."""
    cells_a = {k for k, _ in a.trials.groupby(["env", "baseline"])}
    cells_b = {k for k, _ in b.trials.groupby(["env", "baseline"])}
    rows = []
    for env, baseline in sorted(cells_a & cells_b):
        for metric in METRICS:
            xa = a.trials.loc[(a.trials.env == env) & (a.trials.baseline == baseline), metric].dropna().to_numpy(float)
            xb = b.trials.loc[(b.trials.env == env) & (b.trials.baseline == baseline), metric].dropna().to_numpy(float)
            if len(xa) < 2 or len(xb) < 2:
                continue
            rng = np.random.default_rng(SEED)  # common random numbers: a row does not depend on the others
            low, high = _bootstrap_difference(xa, xb, rng)
            welch = stats.ttest_ind(xb, xa, equal_var=False)
            mwu = stats.mannwhitneyu(xb, xa, alternative="two-sided")
            rows.append({
                "env": env, "baseline": baseline, "metric": metric,
                f"n {a.label}": len(xa), f"n {b.label}": len(xb),
                f"mean {a.label}": float(xa.mean()), f"mean {b.label}": float(xb.mean()),
                f"std {a.label}": float(xa.std(ddof=1)), f"std {b.label}": float(xb.std(ddof=1)),
                "difference": float(xb.mean() - xa.mean()), "ci_low": low, "ci_high": high,
                "welch_p": float(welch.pvalue) if np.isfinite(welch.pvalue) else float("nan"),
                "mannwhitney_p": float(mwu.pvalue),
            })
    return rows


def _curve(side: Side, env: str, baseline: str, column: str, rng: np.random.Generator) -> pd.DataFrame | None:
    if side.curves is None or column not in side.curves.columns:
        return None
    c = side.curves[(side.curves.env == env) & (side.curves.baseline == baseline)].dropna(subset=[column])
    if c.empty:
        return None
    wide = c.pivot_table(index="timesteps", columns="seed", values=column)
    values = wide.to_numpy(float)
    means = np.nanmean(values, axis=1)
    idx = rng.integers(0, values.shape[1], size=(1000, values.shape[1]))
    boot = np.nanmean(values[:, idx], axis=2)  # (timesteps, reps)
    low, high = np.nanpercentile(boot, [2.5, 97.5], axis=1)
    return pd.DataFrame({"timesteps": wide.index.to_numpy(), "mean": means, "low": low, "high": high})


def draw_cell(a: Side, b: Side, env: str, baseline: str, path: Path) -> Path | None:
    fig = new_figure(9.0, 3.4)
    axes = fig.subplots(1, len(CURVES))
    drawn = False
    for ax, (column, title) in zip(axes, CURVES.items(), strict=True):
        for side, colour in ((a, "#7f7f7f"), (b, "#1f77b4")):
            curve = _curve(side, env, baseline, column, np.random.default_rng(SEED))
            if curve is None:
                continue
            n = len(side.trials[(side.trials.env == env) & (side.trials.baseline == baseline)])
            ax.plot(curve.timesteps, curve["mean"], color=colour, label=f"{side.label} (n={n})")
            ax.fill_between(curve.timesteps, curve.low, curve.high, color=colour, alpha=0.2, linewidth=0)
            drawn = True
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("env steps", fontsize=9)
        style_axes(ax)
    if not drawn:
        return None
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{env.removeprefix('pgbaselines/')} · {baseline}: mean over seeds, 95 % bootstrap band", fontsize=10)
    return save_figure(fig, path)


def _fmt(x: float) -> str:
    return "–" if not np.isfinite(x) else (f"{x:.3g}" if abs(x) < 1e4 else f"{x:.0f}")


def write_comparison(folder_a: Path, folder_b: Path, out: Path, label_a: str = "A", label_b: str = "B") -> Path:
    """Compare two report folders into ``out``; returns ``out / "compare.md"``."""
    if label_a == label_b:
        raise ConfigError(f"--label-a and --label-b must differ, both are {label_a!r}")
    a, b = _read_side(folder_a, label_a), _read_side(folder_b, label_b)
    for folder in (out, out / FIGURES_DIR):  # written only into plain folders, never through a link
        if folder.is_symlink():
            raise ConfigError(f"{folder} is a symbolic link; the comparison writes only into plain folders")
    rows = compare_rows(a, b)
    if not rows:
        raise ConfigError(f"{folder_a} and {folder_b} share no (env, baseline) cell with ≥ 2 trials on each side")
    make_folder(out / FIGURES_DIR)
    table = pd.DataFrame(rows)
    atomic_write_text(out / "compare.csv", table.to_csv(index=False, float_format="%.6g"))
    lines = [f"# {label_b} against {label_a}", "",
             f"- {label_a}: `{folder_a}` ({len(a.trials)} trials)",
             f"- {label_b}: `{folder_b}` ({len(b.trials)} trials)",
             f"- written by `pgbaselines compare` at git revision `{git_revision()}`",
             f"- difference = mean {label_b} − mean {label_a}, 95 % percentile bootstrap of independent resamples "
             f"({BOOTSTRAP_REPS} replicates); p-values of Welch's t-test and the Mann–Whitney U test, two-sided. "
             "Seeds are not paired across the two sides.", ""]
    header = ["env", "baseline", "metric", f"{label_a} mean ± std (n)", f"{label_b} mean ± std (n)",
              "difference [95 % CI]", "Welch p", "Mann–Whitney p"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        lines.append("| " + " | ".join([
            r["env"].removeprefix("pgbaselines/"), r["baseline"], METRICS[r["metric"]],
            f"{_fmt(r[f'mean {label_a}'])} ± {_fmt(r[f'std {label_a}'])} ({r[f'n {label_a}']})",
            f"{_fmt(r[f'mean {label_b}'])} ± {_fmt(r[f'std {label_b}'])} ({r[f'n {label_b}']})",
            f"{_fmt(r['difference'])} [{_fmt(r['ci_low'])}, {_fmt(r['ci_high'])}]",
            _fmt(r["welch_p"]), _fmt(r["mannwhitney_p"])]) + " |")
    lines += ["", "## Learning curves", ""]
    for env, baseline in dict.fromkeys((r["env"], r["baseline"]) for r in rows):
        name = f"compare_{env.removeprefix('pgbaselines/')}_{baseline}.png".replace("/", "_")
        if draw_cell(a, b, env, baseline, out / FIGURES_DIR / name) is not None:
            lines += [f"![{env} {baseline}]({FIGURES_DIR}/{name})", ""]
    path = out / "compare.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
