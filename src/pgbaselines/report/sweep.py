"""Report section of an experiment with ``[sweep]``: per swept key, the final metrics against the
value (95 % CIs), as a table and a sensitivity figure.

Every point is a cell of the grid (a variant, or the base baseline at its own setting), so its
statistics are the cell's (``analysis.summarize``); the value on the x axis is read from the
trial config that ran (``RunData.planned``), not from the variant's name.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.report.analysis import CellSummary
from pgbaselines.report.load import RunData
from pgbaselines.report.markdown import fmt_est, markdown_table
from pgbaselines.report.stats import Estimate
from pgbaselines.report.style import new_figure, palette, save_figure, style_axes

PANELS = (("success_rate", "final success rate"), ("final_return", "final return"))


def _setting(run: RunData, env: str, name: str, scope: str, key: str, fallback: Any) -> Any:
    """The value the cell's trials ran with (from their resolved config)."""
    for (e, n, _), cfg in run.planned.items():
        if e == env and n == name:
            return cfg["ppo"][key] if scope == "ppo" else cfg["baseline_config"].get(key, fallback)
    return fallback


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def _fmt(e: Estimate | None, metric: str) -> str:
    return fmt_est(e, metric)


def _points(run: RunData, cells: Mapping[tuple[str, str], CellSummary], points: list[Any]) -> list[dict[str, Any]]:
    rows = []
    for env in run.envs:
        for base in dict.fromkeys(p.base for p in points):
            own = [p for p in points if p.base == base]
            entries = [(p.name, p.value) for p in own]
            if all(p.name != base for p in own):
                entries.append((base, None))  # the base at its own setting, swept values all differ from it
            mine = [{"env": env, "base": base, "name": name, "own": name == base, "cell": cells.get((env, name)),
                     "value": _setting(run, env, name, own[0].scope, own[0].field, value)} for name, value in entries]
            if _numeric([r["value"] for r in mine]):
                mine.sort(key=lambda r: r["value"])
            rows += mine
    return rows


def _figure(run: RunData, key: str, rows: list[dict[str, Any]], fig_dir: Path) -> str | None:
    values = [r["value"] for r in rows]
    numeric = _numeric(values)
    log = numeric and min(values) > 0 and max(values) / min(values) >= 10
    categories = list(dict.fromkeys(map(repr, values)))
    colors = palette(dict.fromkeys(r["base"] for r in rows))
    fig = new_figure(max(6.0, 4.2 * len(run.envs) + 0.5), 6.2)
    span = (max(values) - min(values)) if numeric else 0.0
    axes = np.atleast_2d(fig.subplots(len(PANELS), len(run.envs), squeeze=False))
    for j, env in enumerate(run.envs):
        for i, (metric, label) in enumerate(PANELS):
            ax = axes[i, j]
            for b, (base, color) in enumerate(colors.items()):
                mine = sorted((r for r in rows if r["env"] == env and r["base"] == base and r["cell"] is not None
                               and r["cell"].n_trials),
                              key=lambda r: r["value"] if numeric else categories.index(repr(r["value"])))
                if not mine:
                    continue
                x = np.array([r["value"] if numeric else categories.index(repr(r["value"])) for r in mine], float)
                # a small sideways offset per baseline, so that overlapping intervals stay readable
                dodge = (b - (len(colors) - 1) / 2) * 0.015
                x = x * 10 ** dodge if log else x + dodge * (span if numeric and span else 4.0)
                est = [r["cell"].mean[metric] for r in mine]
                y = np.array([e.value for e in est])
                err = np.array([[e.value - e.low for e in est], [e.high - e.value for e in est]])
                ax.errorbar(x, y, yerr=err, color=color, marker="o", capsize=3, linewidth=1.4, label=base)
                for r, xv, yv in zip(mine, x, y, strict=True):
                    if r["own"]:  # the experiment's own setting: a hollow ring around the point
                        ax.plot(xv, yv, marker="o", markersize=11, markerfacecolor="none", color=color,
                                linestyle="none")
            if log:
                ax.set_xscale("log")
            if not numeric:
                ax.set_xticks(range(len(categories)), categories)
            if metric.endswith("_rate"):
                ax.set_ylim(-0.03, 1.03)
            ax.set_title(f"{env}: {label}" if i == 0 else label, fontsize=9)
            if i == len(PANELS) - 1:
                ax.set_xlabel(key)
            style_axes(ax)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if not handles:
        return None
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8)
    fig.suptitle(f"Sensitivity to {key}", fontsize=11)
    return save_figure(fig, fig_dir / f"sweep_{key}.png").name


def sweep_lines(run: RunData, cells: list[CellSummary], fig_dir: Path) -> list[str]:
    """The sweep section (empty for an experiment without ``[sweep]``)."""
    if "sweep" not in run.document:
        return []
    from pgbaselines.core.config_tools import ConfigError
    from pgbaselines.run.config import experiment_from_document
    from pgbaselines.run.sweep import sweep_points, without_sweep

    lines = ["## Sweep sensitivity", ""]
    try:
        points = sweep_points(run.document, experiment_from_document(without_sweep(run.document)))
    except ConfigError as err:
        return [*lines, f"Not computed: the sweep could not be expanded ({err}).", ""]
    by_key = {(c.env, c.baseline): c for c in cells}
    lines += ["One key at a time: each value of a swept key is a variant of the baseline with only that key "
              "changed (every other setting as the experiment gives it); the baseline itself is the point at its "
              "own setting. Final deterministic evaluation, mean over seeds [95 % stratified-bootstrap CI].", ""]
    for key in dict.fromkeys(p.key for p in points):
        rows = _points(run, by_key, [p for p in points if p.key == key])
        lines += [f"### `{key}`", ""]
        table = []
        for r in rows:
            cell = r["cell"]
            n = f"{cell.n_trials}/{cell.n_planned}" if cell else "–"
            table.append([f"`{r['env']}`", f"**{r['base']}**", repr(r["value"]) + (" (own)" if r["own"] else ""),
                          f"`{r['name']}`", n, _fmt(cell.mean.get("success_rate") if cell else None, "success_rate"),
                          _fmt(cell.mean.get("final_return") if cell else None, "final_return")])
        header = ["env", "baseline", key, "grid entry", "n", "final success rate", "final return"]
        lines += markdown_table(header, table)
        try:
            name = _figure(run, key, rows, fig_dir)
        except Exception as err:  # the report is still written, and says what went wrong
            lines += [f"Not drawn: drawing failed: {type(err).__name__}: {err}.", ""]
            continue
        if name is None:
            lines += ["Not drawn: no complete trials.", ""]
        else:
            lines += [f"![Sensitivity to {key}](figures/{name})", "",
                      "*Mean over seeds with 95 % stratified-bootstrap CIs; a ring marks the experiment's own setting; "
                      "baselines are offset slightly sideways where they would overlap.*", ""]
    return lines

