"""Report section of a tuned experiment (``tuned.toml`` from ``pgbaselines tune``): default and
tuned settings side by side per baseline, P(tuned > default), the optimisation history and the
parameter importances.

The pairs (``<name>-tuned`` ↔ ``<name>``), the tuning budget and the best trials come from the
run folder's experiment (``[tuned]``); the history and the importances from the tuning folder's
snapshot (``tuning/trials.csv``, ``tuning/importances.csv``, written by ``tune``), which this
report copies next to itself, so no database is opened.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.ticker import MaxNLocator

from pgbaselines.core.atomic_io import atomic_write_bytes, remove_file
from pgbaselines.report.analysis import CellSummary
from pgbaselines.report.load import RunData
from pgbaselines.report.markdown import fmt_est, markdown_table, wall_time
from pgbaselines.report.power import needed_text, seeds_needed
from pgbaselines.report.stats import probability_of_improvement
from pgbaselines.report.style import new_figure, palette, save_figure, style_axes
from pgbaselines.run.invocation_log import read_invocations
from pgbaselines.run.portable import portable_command
from pgbaselines.run.store import env_slug

METRICS = (("success_rate", "final success rate"), ("final_return", "final return"))
NOTHING = ("no counted trials, or (importances) fewer than 2 complete trials per study or an objective that did "
           "not vary")


def _snapshot(tuned: dict[str, Any], out: Path, name: str) -> tuple[pd.DataFrame | None, str]:
    """A snapshot file of the tuning folder, copied into the report as ``tuning_<name>``."""
    source = Path(str(tuned.get("tune_dir", ""))) / "tuning" / name
    if not source.is_file():
        remove_file(out / f"tuning_{name}")  # no copy of an earlier report's snapshot lingers
        return None, f"{source} not found (the tuning folder named in [tuned].tune_dir)"
    atomic_write_bytes(out / f"tuning_{name}", source.read_bytes())
    try:
        return pd.read_csv(source), ""
    except (OSError, pd.errors.EmptyDataError, pd.errors.ParserError) as err:
        return None, f"{source} unreadable ({type(err).__name__})"


def _history(env: str, trials: pd.DataFrame, names: list[str], metric: str, fig_dir: Path) -> str | None:
    """Objective per tuning trial (dots), best so far (line), defaults (ring), the pick (star)."""
    rows = trials[(trials["env"] == env) & trials["counted"].astype(str).eq("True")]
    names = [n for n in names if (rows["baseline"] == n).any()]
    if not names:
        return None
    colors = palette(names)
    ncols = min(4, len(names))
    nrows = -(-len(names) // ncols)
    fig = new_figure(3.6 * ncols, 3.0 * nrows + 0.6)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False, sharey=True)).ravel()
    for ax, name in zip(axes, names, strict=False):
        mine = rows[rows["baseline"] == name].sort_values("number")
        done = mine[mine["state"] == "COMPLETE"]
        x, y = done["number"].to_numpy(float), done["value"].to_numpy(float)
        ax.plot(x, y, linestyle="none", marker="o", markersize=4, color=colors[name], label="trial")
        if len(y):
            ax.step(x, np.maximum.accumulate(y), where="post", color=colors[name], linewidth=1.3, label="best so far")
        pruned = mine[mine["state"] == "PRUNED"]["number"].to_numpy(float)
        if len(pruned) and len(y):
            ax.plot(pruned, np.full(len(pruned), np.nanmin(y)), linestyle="none", marker="x", color="grey",
                    label="pruned")
        for flag, style in (("defaults", {"marker": "o", "markersize": 10, "markerfacecolor": "none"}),
                            ("best", {"marker": "*", "markersize": 12})):
            pick = done[done[flag].astype(str).eq("True")]
            if len(pick):
                ax.plot(pick["number"], pick["value"], linestyle="none", color="black", label=flag, **style)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("tuning trial")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        style_axes(ax)
    for ax in axes[len(names):]:
        ax.set_visible(False)
    axes[0].set_ylabel(f"{metric} (mean over tuning seeds)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8)
    fig.suptitle(f"{env}: optimisation history (counted trials)", fontsize=11)
    return save_figure(fig, fig_dir / f"tuning_history_{env_slug(env)}.png").name


def _importances(env: str, imp: pd.DataFrame, names: list[str], fig_dir: Path) -> str | None:
    rows = imp[imp["env"] == env]
    names = [n for n in names if (rows["baseline"] == n).any()]
    if not names:
        return None
    params = list(dict.fromkeys(rows["param"]))
    colors = palette(names)
    fig = new_figure(7.5, 1.2 + 0.45 * len(params) * max(1, len(names)) ** 0.5)
    ax = fig.subplots()
    height = 0.8 / len(names)
    for i, name in enumerate(names):
        mine = rows[rows["baseline"] == name].set_index("param")["importance"]
        y = np.arange(len(params)) + (i - (len(names) - 1) / 2) * height
        ax.barh(y, [float(mine.get(p, 0.0)) for p in params], height=height * 0.92, color=colors[name], label=name)
    ax.set_yticks(np.arange(len(params)), params)
    ax.invert_yaxis()
    ax.set_xlim(0, 1)
    ax.set_xlabel("importance (PED-ANOVA, sums to 1 per baseline)")
    ax.set_title(f"{env}: parameter importances", fontsize=10)
    style_axes(ax)
    ax.legend(fontsize=8, loc="lower right")
    return save_figure(fig, fig_dir / f"tuning_importances_{env_slug(env)}.png").name


def _settings(run: RunData, env: str, tuned_name: str) -> str:
    cell = run.document.get("cell", {}).get(env, {}).get(tuned_name, {})
    parts = [f"ppo.{k} = {v:.4g}" if isinstance(v, float) else f"ppo.{k} = {v!r}"
             for k, v in cell.get("ppo", {}).items()]
    parts += [f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v!r}" for k, v in cell.items() if k != "ppo"]
    return ", ".join(parts) or "–"


def _tuning_invocations(tuned: dict[str, Any]) -> list[str]:
    tune_dir = Path(str(tuned.get("tune_dir", "")))
    invocations, _ = read_invocations(tune_dir / "run.json")  # a missing or damaged tuning log: no lines
    if not invocations:
        return []
    return ["Tuning command(s), " + wall_time(invocations) + " (`RUN`: the tuning folder):", "", "```",
            *[portable_command(i.get("command", []), tune_dir) for i in invocations], "```", ""]


def tuning_lines(run: RunData, cells: list[CellSummary], out: Path, fig_dir: Path, reps: int, seed: int) -> list[str]:
    """The default-against-tuned section (empty for an experiment without ``[tuned]``)."""
    tuned = run.document.get("tuned")
    if not isinstance(tuned, dict) or not isinstance(tuned.get("pairs"), dict):
        return []
    pairs: dict[str, str] = tuned["pairs"]
    by_key = {(c.env, c.baseline): c for c in cells}
    steps = tuned.get("env_steps_per_study", {})
    lines = ["## Default against tuned settings", "",
             f"Tuned by `pgbaselines tune` on experiment `{tuned.get('source')}`: every baseline got the same "
             f"{tuned.get('trials')} tuning trials × {len(tuned.get('seeds', []))} tuning seeds "
             f"({', '.join(map(str, tuned.get('seeds', [])))}) × {tuned.get('iterations')} iterations per env "
             f"(" + ", ".join(f"`{e}` {int(s):,} env steps" for e, s in steps.items()) + " per study), objective "
             f"`{tuned.get('metric')}` (mean over the tuning seeds), pruner `{tuned.get('pruner')}`. Tuned = each "
             f"cell's best counted trial. Both settings are evaluated here on the evaluation seeds "
             f"{', '.join(map(str, run.seeds))}, disjoint from the tuning seeds: mean [95 % CI] and "
             "P(tuned > default) over pairs of seeds (0.5 = no difference) [95 % CI], beside it the seeds per arm "
             "for 80 % power (`pgbaselines.report.power`; ✓: this grid has them).", ""]
    lines += _tuning_invocations(tuned)
    lines += ["Files: `tuning_trials.csv` (every tuning trial: state, objective, per-seed values, settings; "
              "`counted` marks the trials of the budget), `tuning_importances.csv`.", ""]
    trials, why_trials = _snapshot(tuned, out, "trials.csv")
    imp, why_imp = _snapshot(tuned, out, "importances.csv")
    for env in run.envs:
        lines += [f"### `{env}`", ""]
        rows, names = [], []
        for tuned_name, default in pairs.items():
            d, t = by_key.get((env, default)), by_key.get((env, tuned_name))
            if d is None or t is None:
                continue
            names.append(default)
            row = [f"**{default}**", f"{d.n_trials}/{t.n_trials}"]
            for metric, _ in METRICS:
                poi = (probability_of_improvement(t.values[metric], d.values[metric], reps=reps, seed=seed)
                       if d.values and t.values else None)
                power = (needed_text(seeds_needed(t.values[metric], d.values[metric], seed=seed),
                                     min(d.n_trials, t.n_trials)) if poi is not None else "–")
                row += [fmt_est(d.mean.get(metric), metric), fmt_est(t.mean.get(metric), metric), fmt_est(poi, "poi"),
                        power]
            best = tuned.get("best", {}).get(env, {}).get(default, {})
            start = f"{best['defaults_value']:.4g}" if "defaults_value" in best else "–"
            objective = f"{start} → {best['value']:.4g} (trial {best['trial']})" if "value" in best else "–"
            rows.append([*row, objective, _settings(run, env, tuned_name)])
        header = ["baseline", "n (default/tuned)"]
        for _, label in METRICS:
            header += [f"default {label}", f"tuned {label}", f"P(tuned > default), {label}", "seeds/arm"]
        lines += markdown_table([*header, "tuning objective: defaults → best", "tuned settings"], rows)
        for title, draw, why in (
            ("Optimisation history", lambda env=env, names=names: _history(env, trials, names, str(
                tuned.get("metric")), fig_dir) if trials is not None else None, why_trials),
            ("Parameter importances", lambda env=env, names=names: _importances(env, imp, names, fig_dir)
             if imp is not None else None, why_imp),
        ):
            lines += [f"#### {title}", ""]
            try:
                name = draw()
            except Exception as err:  # the report is still written, and says what went wrong
                name, why = None, f"drawing failed: {type(err).__name__}: {err}"
            lines += [f"![{title}, {env}](figures/{name})", ""] if name else [f"Not drawn: {why or NOTHING}.", ""]
    return lines


def variant_sections(run: RunData, cells: list[CellSummary], out: Path, reps: int, seed: int) -> str:
    """The sweep and tuning sections of the report, as text to append (empty when neither applies)."""
    from pgbaselines.report.style import FIGURES_DIR
    from pgbaselines.report.sweep import sweep_lines

    fig_dir = out / FIGURES_DIR
    lines = sweep_lines(run, cells, fig_dir) + tuning_lines(run, cells, out, fig_dir, reps, seed)
    return "\n" + "\n".join(lines).rstrip() + "\n" if lines else ""
