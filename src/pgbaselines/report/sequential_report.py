"""The report's section on ``run --until-decided`` (a run folder with ``looks.json``): each claim's
and comparison's verdict at the last look with its confidence sequence, the look at which it was
decided and the seeds it used, and a figure of the path (the interval against seeds per arm at
every look); and the ``round`` column of trials.csv. The fixed-n tables stay as they are.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.report.load import RunData
from pgbaselines.report.sequential_claims import UNDECIDED
from pgbaselines.report.style import FIGURES_DIR, new_figure, save_figure, style_axes
from pgbaselines.run.looks import read_looks, trial_round

FIGURE = "until_decided.png"
PANELS_PER_ROW = 4


def looks_of(run: RunData) -> tuple[dict[str, Any] | None, str]:
    """The run folder's verified looks record (None without one) and, if it cannot be read, why."""
    try:
        return read_looks(run.run_dir), ""
    except ConfigError as err:
        return None, str(err)


def with_rounds(every: pd.DataFrame, run: RunData, record: dict[str, Any] | None) -> pd.DataFrame:
    """trials.csv with a ``round`` column (the round that trained each trial) when the run has looks."""
    if record is None or not len(every):
        return every
    rounds = [trial_round(record, e, b, int(s), lambda env, seed: not run.is_excluded(env, seed))
              for e, b, s in zip(every["env"], every["baseline"], every["seed"], strict=True)]
    return every.assign(round=pd.array(rounds, dtype="Int64"))


def _decided_at(item_id: str, looks: list[dict[str, Any]]) -> tuple[int, int] | None:
    """(look, seeds) of the first look from which on the item has had its last verdict, None if
    that verdict is undecided (a value claim that agreed may disagree later, never the reverse)."""
    path = [(int(look["look"]), i) for look in looks for i in look["items"] if i["id"] == item_id]
    if not path or path[-1][1]["verdict"] in UNDECIDED:
        return None
    since = len(path) - 1
    while since > 0 and path[since - 1][1]["verdict"] == path[-1][1]["verdict"]:
        since -= 1
    return path[since][0], int(path[since][1]["n"])


def _interval_text(item: dict[str, Any]) -> str:
    return "; ".join(f"{k} [{lo:.3g}, {hi:.3g}]" if k == "mean" else f"{k}: [{lo:.3f}, {hi:.3f}]"
                     for k, (lo, hi) in item["intervals"].items()) or "–"


def _path_figure(record: dict[str, Any], fig_dir: Path) -> str:
    """Interval against seeds per arm at every look, one panel per sequential item; the file name."""
    looks = record["looks"]
    last = looks[-1]["items"]
    ids = [i["id"] for i in last if i["sequential"] and i["intervals"]]
    if not ids:
        return ""
    rows = math.ceil(len(ids) / PANELS_PER_ROW)
    fig = new_figure(3.2 * min(len(ids), PANELS_PER_ROW), 2.4 * rows)
    axes = np.atleast_1d(fig.subplots(rows, min(len(ids), PANELS_PER_ROW), squeeze=False)).ravel()
    band = record["settings"]["equivalence_band"]
    for ax, item_id in zip(axes, ids, strict=False):
        path = [(i["n"], i["intervals"]) for look in looks for i in look["items"] if i["id"] == item_id]
        for k, key in enumerate(path[-1][1]):
            n = [p[0] for p in path if key in p[1]]
            low = [p[1][key][0] for p in path if key in p[1]]
            high = [p[1][key][1] for p in path if key in p[1]]
            ax.fill_between(n, low, high, alpha=0.2, color=f"C{k}", label=key)
            ax.vlines(n, low, high, color=f"C{k}", linewidth=1.2)  # the interval at each look
        if any(key != "mean" for key in path[-1][1]):
            ax.axhline(0.5, color="black", linewidth=0.6)
            ax.axhspan(band[0], band[1], color="grey", alpha=0.15)
        decided = _decided_at(item_id, looks)
        if decided is not None:
            ax.axvline(decided[1], color="black", linestyle=":", linewidth=0.8)
        ax.set_title(item_id if len(item_id) <= 40 else item_id[:39] + "…", fontsize=8)
        ax.set_xlabel("seeds per arm", fontsize=8)
        style_axes(ax)
        if len(path[-1][1]) > 1:
            ax.legend(fontsize=6)
    for ax in axes[len(ids):]:
        ax.set_visible(False)
    save_figure(fig, fig_dir / FIGURE)
    return FIGURE


def sequential_lines(run: RunData, record: dict[str, Any] | None, problem: str, out: Path) -> list[str]:
    """The report.md section (empty for a run without looks)."""
    if record is None:
        return ["## Until decided", "", f"looks.json could not be used: {problem}", ""] if problem else []
    looks, settings = record["looks"], record["settings"]
    lines = ["## Until decided (anytime-valid confidence sequences)", ""]
    if not looks:
        return [*lines, "No look is recorded yet (round 0 is not complete).", ""]
    plan = record["plan"]
    done = looks[-1]["next"] is None
    lines += [f"`run --until-decided --round {settings['round']} --max-seeds {settings['max_seeds']}`: α = "
              f"{settings['alpha']:g} per claim and comparison over all looks, equivalence band "
              f"[{settings['equivalence_band'][0]:g}, {settings['equivalence_band'][1]:g}] of P(X > Y); the seed list "
              f"(fixed in advance) runs {plan[0]}–{plan[-1]} ({len(plan)} seeds); {len(looks)} look(s), "
              + ("finished: nothing undecided below the cap." if done else "**not finished**: rerun the command."),
              "", "The fixed-n tables above count the whole seed list as planned; a cell stops early once the "
              "claims and comparisons on it are decided. Method: README, Until decided.", ""]
    capped = set(looks[-1]["capped"])
    rows = []
    for item in looks[-1]["items"]:
        decided = _decided_at(item["id"], looks)
        verdict = item["verdict"] + (" (at the cap)" if item["id"] in capped else "")
        verdict = verdict if item["sequential"] else "– (fixed-n verdict)"
        at = f"look {decided[0]}, {decided[1]} seeds" if decided else "–"
        rows.append([item["id"], verdict, _interval_text(item), str(item["n"]), at, item["reason"]])
    header = ["claim / comparison", "verdict", "confidence sequence", "seeds per arm", "decided at", "why"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in rows]
    lines.append("")
    figure = _path_figure(record, out / FIGURES_DIR)
    if figure:
        lines += [f"![Interval against seeds per arm at every look]({FIGURES_DIR}/{figure})", "",
                  "Each panel: the confidence sequence at every look (shaded); for P(X > Y) the line at 0.5 and "
                  "the equivalence band (grey); dotted: the look at which it was decided.", ""]
    seeds = ", ".join(f"{env.removeprefix('pgbaselines/')}/{b} {n}" for env, b, n in looks[-1]["seeds"])
    lines += [f"Seeds per cell at the last look: {seeds}.", ""]
    return lines
