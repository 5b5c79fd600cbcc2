"""Figures from the trials' series: learning curves, advantage spread, gradient variance, outcomes.

Every function draws one env's figure from the complete trials and returns a ``FigureResult``:
either the written file or the reason it was not drawn (the report prints that reason; a
figure is never drawn from inputs that are not there). Bands are over seeds: mean ± std for
learning curves (as the paper's Figs. 3, 6, 7 show), percentiles of the advantage (Fig. 5).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.ticker import EngFormatter

from pgbaselines.envs.outcomes import EPISODE_OUTCOMES
from pgbaselines.report.analysis import CellSummary
from pgbaselines.report.load import RunData, TrialData, series
from pgbaselines.report.style import new_figure, save_figure, style_axes
from pgbaselines.run.store import env_slug

ADVANTAGE_BLOCK = 10  # iterations averaged per point of the advantage-spread plot (paper Fig. 5)
OUTCOME_LABELS = {o.rate_column: o.name for o in EPISODE_OUTCOMES}


@dataclass(frozen=True)
class FigureResult:
    """A figure of the report: its file (relative to the report folder) or why it is missing."""

    key: str  # e.g. "curves", "advantage"
    env: str
    title: str
    path: str | None = None
    caption: str = ""
    skipped: str = ""  # the reason, when path is None


def _by_baseline(run: RunData, env: str) -> dict[str, list[TrialData]]:
    out = {}
    for name in run.baselines:
        trials = run.complete_trials(env, name)
        if trials:
            out[name] = trials
    return out


def _steps_per_iteration(run: RunData, env: str) -> int | None:
    budget = run.trial_budget(env)
    return budget["n_steps"] * budget["n_envs"] if budget else None


def _band(ax: object, x: np.ndarray, mean: np.ndarray, std: np.ndarray, color: str, label: str) -> None:
    ax.plot(x, mean, color=color, linewidth=1.6, label=label)  # type: ignore[attr-defined]
    ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)  # type: ignore[attr-defined]


def _add_steps_axis(ax: object, steps_per_iteration: int | None) -> None:
    """A top axis in env steps, so a curve reads both as the paper's iterations and as samples."""
    if not steps_per_iteration:
        return
    k = float(steps_per_iteration)
    top = ax.secondary_xaxis("top", functions=(lambda it: it * k, lambda s: s / k))  # type: ignore[attr-defined]
    top.set_xlabel("env steps", fontsize=8)
    top.tick_params(labelsize=8)
    top.xaxis.set_major_formatter(EngFormatter(places=1, sep=""))  # 1.5k, not a second "2k"


# ---- learning curves ---------------------------------------------------------------------------
CURVE_PANELS = (
    ("progress", "rollout/episode_return", "training return (rollouts)", None),
    ("progress", "rollout/outcome_success_rate", "training success rate", (-0.03, 1.03)),
    ("eval", "eval/return", "evaluation return (deterministic)", None),
    ("eval", "eval/success_rate", "evaluation success rate", (-0.03, 1.03)),
)


def learning_curves(
    run: RunData, env: str, out_dir: Path, colors: Mapping[str, str],
    return_references: list[tuple[float, str]] | None = None,
) -> FigureResult:
    """Return and success rate vs PPO iteration, mean ± std over seeds, training and eval;
    ``return_references`` (value, label) are drawn as dashed lines on the training-return panel
    (the paper's read-off returns, for the ``paper`` experiment)."""
    title = "Learning curves"
    groups = _by_baseline(run, env)
    if not groups:
        return FigureResult("curves", env, title, skipped="no complete trials")
    fig = new_figure(11, 7)
    axes = fig.subplots(2, 2, sharex=True)
    steps = _steps_per_iteration(run, env)
    for ax, (source, metric, label, ylim) in zip(axes.ravel(), CURVE_PANELS, strict=True):
        for name, trials in groups.items():
            # Iterations in which no seed's rollout ended an episode have no rate: left out, so
            # the line joins the iterations that have one instead of breaking into fragments.
            table = series(trials, metric, source).dropna(how="all")
            if table.empty:
                continue
            n = table.notna().sum(axis=1)
            mean = table.mean(axis=1, skipna=True)
            std = table.std(axis=1, ddof=0, skipna=True).where(n > 0)
            x = table.index.to_numpy(dtype=float)
            marker = "o" if source == "eval" and len(x) <= 30 else None
            _band(ax, x, mean.to_numpy(), std.to_numpy(), colors[name], f"{name} (n={len(trials)})")
            if marker:
                ax.plot(x, mean.to_numpy(), linestyle="none", marker=marker, markersize=3, color=colors[name])
        if metric == "rollout/episode_return":
            for value, text in return_references or []:
                ax.axhline(value, color="black", linestyle="--", linewidth=0.9, alpha=0.7)
                ax.annotate(text, (0.01, value), xycoords=("axes fraction", "data"), fontsize=7, va="bottom")
        ax.set_title(label, fontsize=10)
        if ylim:
            ax.set_ylim(*ylim)
        style_axes(ax)
    for ax in axes[1]:
        ax.set_xlabel("PPO iteration")
    for ax in axes[0]:
        _add_steps_axis(ax, steps)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if not handles:
        handles, labels = axes[1, 1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=max(1, len(labels)), fontsize=9)
    fig.suptitle(f"{env}: learning curves (mean ± std over seeds)", fontsize=11)
    path = save_figure(fig, out_dir / f"curves_{env_slug(env)}.png")
    return FigureResult(
        "curves", env, title, path.name,
        caption="Mean ± std over seeds. Training curves: episodes that ended in each iteration's rollouts "
        "(stochastic policy); evaluation: the deterministic policy on held-out seeds.",
    )


# ---- advantage spread (paper Fig. 5) -----------------------------------------------------------
_PCTS = ("p5", "p25", "p50", "p75", "p95")


def _advantage_blocks(trials: list[TrialData], block: int) -> pd.DataFrame | None:
    """Percentiles of the raw advantage, averaged over seeds per iteration, then over blocks of
    ``block`` iterations; indexed by the block's centre iteration."""
    columns = {}
    for p in _PCTS:
        table = series(trials, f"advantage/{p}")
        if table.empty:
            return None
        columns[p] = table.mean(axis=1, skipna=True)
    frame = pd.DataFrame(columns).dropna()
    if frame.empty:
        return None
    groups = (frame.index.to_numpy() - 1) // block
    blocks = frame.groupby(groups).mean()
    centres = frame.index.to_series().groupby(groups).mean()
    blocks.index = centres.to_numpy()
    return blocks


def _spread_panel(ax: object, blocks: pd.DataFrame, color: str, label: str) -> None:
    """Filled bands: light p5–p95, dark p25–p75, line the median."""
    x = blocks.index.to_numpy(dtype=float)
    ax.fill_between(x, blocks["p5"], blocks["p95"], color=color, alpha=0.18, linewidth=0)  # type: ignore[attr-defined]
    ax.fill_between(x, blocks["p25"], blocks["p75"], color=color, alpha=0.4, linewidth=0, label=label)  # type: ignore[attr-defined]
    ax.plot(x, blocks["p50"], color=color, linewidth=1.5)  # type: ignore[attr-defined]


def _spread_outline(ax: object, blocks: pd.DataFrame, color: str, label: str) -> None:
    """The same percentiles as lines, to lie on top of another baseline's filled bands."""
    x = blocks.index.to_numpy(dtype=float)
    for lo, hi, style in (("p5", "p95", ":"), ("p25", "p75", "--")):
        ax.plot(x, blocks[lo], color=color, linestyle=style, linewidth=1.3)  # type: ignore[attr-defined]
        ax.plot(x, blocks[hi], color=color, linestyle=style, linewidth=1.3)  # type: ignore[attr-defined]
    ax.plot(x, blocks["p50"], color=color, linewidth=1.6, label=label)  # type: ignore[attr-defined]


def advantage_percentile_figure(run: RunData, env: str, out_dir: Path, colors: Mapping[str, str]) -> FigureResult:
    """Raw advantage (before PPO's normalisation) percentiles over iterations: ``oc`` against
    ``vpi`` in the first panel (the paper's comparison), then one small panel per baseline."""
    title = "Advantage spread"
    blocks: dict[str, pd.DataFrame] = {}
    n_iter = max((len(t.progress) for t in run.complete_trials(env)), default=0)
    block = ADVANTAGE_BLOCK if n_iter >= 2 * ADVANTAGE_BLOCK else 1
    for name, trials in _by_baseline(run, env).items():
        b = _advantage_blocks(trials, block)
        if b is not None:
            blocks[name] = b
    if not blocks:
        return FigureResult("advantage", env, title, skipped="no advantage percentiles in progress.csv")
    pair = [n for n in ("vpi", "oc") if n in blocks]
    panels = ([("oc vs vpi", pair)] if len(pair) == 2 else []) + [(n, [n]) for n in blocks]
    ncols = min(3, len(panels))
    nrows = -(-len(panels) // ncols)
    fig = new_figure(4.2 * ncols, 3.3 * nrows + 0.5)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)).ravel()
    for ax, (label, names) in zip(axes, panels, strict=False):
        if len(names) == 2:  # oc filled behind, vpi as lines on top
            _spread_panel(ax, blocks["oc"], colors["oc"], "oc (bands)")
            _spread_outline(ax, blocks["vpi"], colors["vpi"], "vpi (lines)")
            ax.legend(fontsize=8, loc="upper right")
        else:
            _spread_panel(ax, blocks[names[0]], colors[names[0]], names[0])
        ax.axhline(0.0, color="black", linewidth=0.7, alpha=0.6)
        ax.set_title(label, fontsize=10)
        style_axes(ax)
    for i, ax in enumerate(axes):
        if i >= len(panels):
            ax.set_visible(False)
        elif i + ncols >= len(panels):  # lowest visible panel of its column
            ax.xaxis.set_tick_params(labelbottom=True)
            ax.set_xlabel("PPO iteration")
    for i in range(0, len(axes), ncols):
        axes[i].set_ylabel("raw advantage A_t")
    every = f"averaged every {block} iterations" if block > 1 else "per iteration (run too short to average every 10)"
    fig.suptitle(f"{env}: advantage spread, seeds' mean percentiles, {every}", fontsize=11)
    path = save_figure(fig, out_dir / f"advantage_{env_slug(env)}.png")
    return FigureResult(
        "advantage", env, title, path.name,
        caption=f"Raw advantages A_t = G^λ_t − b(s_t) before PPO's minibatch normalisation: light band p5–p95, "
        f"dark band p25–p75, line the median (in the overlay panel vpi's are drawn as dotted p5/p95, dashed "
        f"p25/p75 and solid median lines); percentiles averaged over seeds, {every}. "
        "The paper's Fig. 5: with the OC baseline the spread stays wide early on; with V^π it narrows around 0.",
    )


# ---- policy-gradient variance --------------------------------------------------------------------
def gradient_variance(run: RunData, env: str, out_dir: Path, colors: Mapping[str, str]) -> FigureResult:
    """tr Cov of the minibatch policy gradients per iteration, log scale: geometric mean over
    seeds with a ×/÷ one geometric-std band (a variance spans decades, so the mean ± std of the
    raw values would go negative on a log axis)."""
    title = "Policy-gradient variance"
    fig = new_figure(8, 4.2)
    ax = fig.subplots()
    drawn = 0
    for name, trials in _by_baseline(run, env).items():
        table = series(trials, "pg/variance")
        if table.empty:
            continue
        logs = np.log10(table.where(table > 0))
        if logs.notna().sum().sum() == 0:
            continue
        mean, std = logs.mean(axis=1, skipna=True), logs.std(axis=1, ddof=0, skipna=True).fillna(0.0)
        x = logs.index.to_numpy(dtype=float)
        ax.plot(x, 10 ** mean, color=colors[name], linewidth=1.5, label=f"{name} (n={len(trials)})")
        ax.fill_between(x, 10 ** (mean - std), 10 ** (mean + std), color=colors[name], alpha=0.2, linewidth=0)
        drawn += 1
    if not drawn:
        return FigureResult("pg_variance", env, title, skipped="no pg/variance values (measure_pg_variance off?)")
    ax.set_yscale("log")
    ax.set_xlabel("PPO iteration")
    ax.set_ylabel("tr Cov of minibatch gradients")
    ax.set_title(f"{env}: policy-gradient variance (geometric mean ×/÷ geometric std over seeds)", fontsize=10)
    style_axes(ax)
    ax.legend(fontsize=9)
    path = save_figure(fig, out_dir / f"pg_variance_{env_slug(env)}.png")
    return FigureResult(
        "pg_variance", env, title, path.name,
        caption="Variance of the actor-loss gradient across the first epoch's minibatches "
        "(pgbaselines.harness.metrics); "
        "compare baselines at equal batch size only.",
    )


def value_gap_figure(run: RunData, env: str, out_dir: Path, colors: Mapping[str, str]) -> FigureResult:
    """Per outcome with episodes, the baseline's value minus the Monte-Carlo return over the last
    steps before it (``value_gap/<outcome>``, harness/metrics.py) per iteration, mean over seeds."""
    from pgbaselines.envs.outcomes import EPISODE_OUTCOMES
    from pgbaselines.harness.metrics import VALUE_GAP_STEPS

    title = "Value against return before each outcome"
    by_label = {o.label: {name: series(trials, f"value_gap/{o.label}")
                          for name, trials in _by_baseline(run, env).items()} for o in EPISODE_OUTCOMES}
    shown = [lab for lab, tables in by_label.items()
             if any(t.notna().any().any() for t in tables.values() if not t.empty)]
    if not shown:
        return FigureResult("value_gap", env, title,
                            skipped="no trial recorded value_gap/… (no trials here, no episode ended, or a run "
                            "older than these diagnostics)")
    fig = new_figure(4.0 * len(shown), 3.6)
    axes = np.atleast_1d(fig.subplots(1, len(shown), squeeze=False)[0])
    for ax, label in zip(axes, shown, strict=True):
        for name, table in by_label[label].items():
            if table.empty or not table.notna().any().any():
                continue
            mean = table.mean(axis=1, skipna=True)
            ax.plot(mean.index.to_numpy(dtype=float), mean.to_numpy(), ".-", color=colors[name], linewidth=1.2,
                    markersize=3, label=name)
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_title(f"before {label}", fontsize=10)
        ax.set_xlabel("PPO iteration")
        style_axes(ax)
    axes[0].set_ylabel("V(s_t) − G_t")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{env}: baseline value minus Monte-Carlo return, last {VALUE_GAP_STEPS} steps (mean over seeds)",
                 fontsize=10)
    path = save_figure(fig, out_dir / f"value_gap_{env_slug(env)}.png")
    return FigureResult(
        "value_gap", env, title, path.name,
        caption=f"Over the last {VALUE_GAP_STEPS} steps of the rollout episodes that ended with each outcome: the "
        "value the baseline's advantage compares returns with (V^π; V_oc for OC) minus the discounted return-to-go "
        "within the episode, per iteration, mean over seeds (iterations without such an episode are gaps). Far above 0 "
        "before collisions: the baseline rates states about to crash as good ones.")


# ---- final outcome rates -------------------------------------------------------------------------
def outcome_bars(
    cells: list[CellSummary], env: str, out_dir: Path, colors: Mapping[str, str],
    has_trap: bool, paper_points: Mapping[tuple[str, str], float] | None = None,
) -> FigureResult:
    """Final evaluation outcome rates per baseline with 95 % bootstrap CI error bars; for a trap
    env success and trap come first (the paper's Table II), with the paper's values as
    diamonds when given (``paper_points[(baseline, rate)]``)."""
    title = "Final outcome rates"
    cells = [c for c in cells if c.env == env and c.n_trials]
    if not cells:
        return FigureResult("outcomes", env, title, skipped="no complete trials")
    rates = ["success_rate", "trap_rate", "collision_rate", "timeout_rate"] if has_trap else [
        "success_rate", "collision_rate", "timeout_rate"]
    fig = new_figure(max(6.5, 2.0 + 0.45 * len(rates) * len(cells)), 4.3)
    ax = fig.subplots()
    width = 0.8 / len(cells)
    for i, cell in enumerate(cells):
        x = np.arange(len(rates)) + (i - (len(cells) - 1) / 2) * width
        est = [cell.mean[r] for r in rates]
        values = np.array([e.value for e in est])
        err = np.array([[e.value - e.low for e in est], [e.high - e.value for e in est]])
        ax.bar(x, values, width=width * 0.92, color=colors[cell.baseline], label=f"{cell.baseline} (n={cell.n_trials})",
               yerr=err, capsize=3, error_kw={"linewidth": 1.0})
        for j, rate in enumerate(rates):
            ref = (paper_points or {}).get((cell.baseline, rate))
            if ref is not None:
                ax.plot(x[j], ref, marker="D", color="black", markerfacecolor="white", markersize=6, linestyle="none",
                        label="paper" if "paper" not in ax.get_legend_handles_labels()[1] else None)
    ax.set_xticks(np.arange(len(rates)), [OUTCOME_LABELS[r] for r in rates])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("rate over evaluation episodes")
    ax.set_title(f"{env}: final deterministic evaluation (mean, 95 % bootstrap CI)", fontsize=10)
    style_axes(ax)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8)
    path = save_figure(fig, out_dir / f"outcomes_{env_slug(env)}.png")
    caption = "Bars: mean over seeds of the final evaluation's outcome rates; error bars: 95 % stratified-bootstrap CI."
    if paper_points:
        caption += " White diamonds: the paper's reported values, on the bar of the baseline they belong to."
    return FigureResult("outcomes", env, title, path.name, caption=caption)
