"""The calibration report: ``candidates.csv`` (every figure of every candidate) and ``calibration.md``
(per env: the rule, the targets, each candidate's rates with their 95 % intervals over seeds, the
rule's distance, the pick, which candidates cannot be told apart from it, and whether the paper's
figures lie inside the pick's intervals)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pgbaselines.run.store import atomic_write_text, write_csv
from pgbaselines.tools.calibration_stats import BOOTSTRAP_REPS

INTERVALS = ("success_rate", "trap_rate", "collision_rate", "timeout_rate", "distance", "d_diff", "success_diff")
COLUMNS = ["env", "candidate", "role", "env_config", "ppo", "random_goal", "random_trap", "random_collision",
           "random_timeout", "precondition", "seeds_done", "trained_at",
           *(f"{k}{end}" for k in INTERVALS[:5] for end in ("", "_lo", "_hi")), "return", "target_inside",
           "picked", *(f"{k}{end}" for k in INTERVALS[5:] for end in ("", "_lo", "_hi")), "told_apart", "note"]
TABLE = [("candidate", "candidate"), ("role", "role"), ("precondition", "precondition"), ("seeds", "seeds_done"),
         ("success", "success_rate"), ("trap", "trap_rate"), ("collision", "collision_rate"),
         ("timeout", "timeout_rate"), ("return", "return"), ("d", "distance"), ("picked", "picked"),
         ("d − d(pick)", "d_diff"), ("told apart", "told_apart")]


def _num(v: Any) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}" if isinstance(v, float) \
        else str(v)


def cell(row: Mapping[str, Any], key: str) -> str:
    """One table cell: a rate or distance as ``mean [low, high]``, a flag as a word."""
    if key in INTERVALS:
        if not isinstance(row.get(key), float):
            return "–"
        return f"{row[key]:.2f} [{_num(row.get(key + '_lo'))}, {_num(row.get(key + '_hi'))}]"
    if key == "picked":
        return "**picked**" if row.get(key) else ""
    if key == "told_apart":
        return "" if key not in row else "yes" if row[key] else "**no**"
    if key == "return":
        return "–" if not isinstance(row.get(key), float) else f"{row[key]:.0f}"
    return _num(row.get(key))


def verdict(rows: list[Mapping[str, Any]], n_seeds: int) -> list[str]:
    """What the rule picks on one env and how sure that is, in sentences."""
    pick = next((r for r in rows if r["picked"]), None)
    waiting = [r["candidate"] for r in rows if r["role"] == "candidate" and (
        r["precondition"] == "not probed" or (r["precondition"] == "met" and r["seeds_done"] < n_seeds))]
    lines = []
    if pick is None:
        lines.append("No candidate is eligible yet (precondition met and every seed trained): nothing picked.")
    else:
        apart = [r for r in rows if "told_apart" in r]
        same = [r["candidate"] for r in apart if not r["told_apart"]]
        so_far = "**Provisional** (candidates still to probe or train, listed below): among those done, the rule" \
            if waiting else "The rule"
        lines.append(f"{so_far} picks `{pick['candidate']}` (d = {cell(pick, 'distance')}).")
        if same:
            lines.append("It cannot be told apart from " + ", ".join(f"`{n}`" for n in same)
                         + ": the 95 % interval of the difference in d contains 0.")
        elif apart:
            lines.append("It is told apart from every other eligible candidate (each difference in d excludes 0).")
        inside = [r["candidate"] for r in rows if r.get("target_inside") and r["role"] == "candidate"]
        lines.append(("The paper's figures lie inside the pick's 95 % intervals." if pick.get("target_inside") else
                      "The paper's figures lie outside the pick's 95 % intervals.")
                     + (" Candidates whose intervals hold them: " + ", ".join(f"`{n}`" for n in inside) + "."
                        if inside else " No finished candidate's intervals hold them: none reproduces the paper's "
                        "control arm."))
    if waiting:
        lines.append("Not eligible yet (not probed, or seeds left to train): " + ", ".join(f"`{n}`" for n in waiting)
                     + "; the pick can change when they finish.")
    return [" ".join(lines), ""]


def write_calibration_report(plan: Any, rows: list[dict[str, Any]], out: Path, revision: str,
                             command: str) -> Path:
    """``candidates.csv`` and ``calibration.md``: every candidate, its figures and the rule's pick
    (``plan``: a ``calibration.CalibrationPlan``; not imported here, which imports this module)."""
    write_csv(out / "candidates.csv", rows, COLUMNS)
    seeds = plan.seeds
    shown = ", ".join(map(str, seeds)) if len(seeds) <= 6 else f"{len(seeds)} seeds {seeds[0]}…{seeds[-1]}"
    lines = [f"# Calibration `{plan.name}`", "", plan.description.strip(), "",
             f"Control arm: `{plan.control}` of experiment `{plan.experiment}` (its budget, engine and PPO "
             f"settings), {shown}; random-policy probe over {plan.random_episodes} episodes of the untrained "
             "policy (same network, log σ and observation normalisation).", "",
             f"Made by `{command}` at revision `{revision}` (`RUN`: the calibration folder); the control-arm "
             "trials of each candidate were trained at the revisions in `candidates.csv`'s `trained_at`.", "",
             "**Rule.** Among the candidates of an env that meet the probe's precondition, have every seed "
             "trained and are not ablations, pick the one whose mean final evaluation (deterministic policy) "
             "minimises d = |success − target success| + |trap − target trap|; ties go to the first listed. "
             "The OC baseline is never run here.", "",
             f"**Precision.** Each figure is the mean over seeds of each seed's final evaluation, with its 95 % "
             f"percentile bootstrap interval over seeds ({BOOTSTRAP_REPS} resamples). `d − d(pick)`: an eligible "
             "candidate's distance minus the pick's, with its interval (the two candidates' seeds resampled "
             "independently); `told apart` is **no** when that interval contains 0.", ""]
    for target in plan.envs:
        mine = [r for r in rows if r["env"] == target.id]
        lines += [f"## {target.id}", "",
                  f"Targets: success {target.target_success}, trap {target.target_trap} ({target.source}). "
                  f"Precondition: random goal ≥ {target.min_random_goal}"
                  + (", random trap > random goal." if target.random_trap_above_goal else "."), "",
                  *verdict(mine, len(seeds))]
        lines.append("| " + " | ".join(h for h, _ in TABLE) + " |")
        lines.append("|" + "---|" * len(TABLE))
        lines += ["| " + " | ".join(cell(r, k).replace("|", "\\|") for _, k in TABLE) + " |" for r in mine]
        lines += ["", "Settings and the random policy's outcomes (goal / trap / collision / timeout):", ""]
        for r in mine:
            probe = " / ".join(_num(r.get(f"random_{k}")) for k in ("goal", "trap", "collision", "timeout"))
            ppo = f", PPO `{r['ppo']}`" if r["ppo"] != "{}" else ""
            note = f" — {r['note']}" if r["note"] else ""
            lines.append(f"- `{r['candidate']}`: env `{r['env_config']}`{ppo}; random {probe}{note}")
        lines.append("")
    path = out / "calibration.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


__all__ = ["COLUMNS", "write_calibration_report"]
