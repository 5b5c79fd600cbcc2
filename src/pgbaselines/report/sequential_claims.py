"""Every claim and comparison of a run at one look of ``run --until-decided``, from confidence
sequences (``pgbaselines.report.sequential``) instead of the fixed-n bootstrap.

What is checked (each an ``Item``):

- every ``[[claim]]`` (``pgbaselines.run.claims``): a value / below / above claim from the CS of
  the cell's mean over its seeds (the seed list's order), the quantity mapped to [0, 1] by its
  bounds; a greater / best claim from the CS of P(X > Y) over seed-paired arms, each of a best
  claim's k comparisons at α/k (Bonferroni) so that the claim keeps its error rate α;
- every comparison of the fixed-n report (``pgbaselines.report.analysis``): each baseline against
  ``vpi`` on the final success rate and on the final return, better / worse / practically
  equivalent / undecided.

Bounds of one seed's value: a rate (a name ending in ``_rate``) lies in [0, 1]; a return in the
bounds ``return_bounds`` derives from the env's TaskSpec (conservative: at most
``max_episode_steps`` step rewards plus one terminal reward and the timeout reward); a claim's own
``bounds`` key overrides both. A sum of metrics adds the bounds, a subtracted one (``minus``, late −
early) subtracts them. A claim without known bounds, a ``baseline_info`` claim (one figure shared
by the trials, not an outcome per seed) and a claim whose data the run lacks are not sequential:
they never ask for seeds and keep the fixed-n report's verdict.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pgbaselines.report.analysis import POI_METRICS, REFERENCE
from pgbaselines.report.claims import NotRecorded, claim_values_by_seed
from pgbaselines.report.load import RunData
from pgbaselines.report.sequential import (
    GRID,
    bound_verdict,
    comparison_verdicts,
    confidence_sequence,
    mean_sequence,
    paired_statistic,
    relation_verdict,
    value_verdict,
)
from pgbaselines.run.claims import Claim, SequentialConfig, parse_claims

RETURN_METRICS = ("final_return", "final_training_return", "mean_training_return", "rollout/episode_return",
                  "eval/return")
UNDECIDED = ("inconclusive", "undecided")


@dataclass(frozen=True)
class Item:
    """One claim or comparison at one look."""

    id: str
    kind: str  # "claim" | "comparison"
    cells: tuple[tuple[str, str], ...]  # (env, baseline) of each arm
    verdict: str  # sequential.CLAIM_VERDICTS or sequential.COMPARISON_VERDICTS
    reason: str
    n: int = 0  # seeds (of one arm) or seed pairs behind the interval
    intervals: dict[str, list[float]] = field(default_factory=dict)  # "mean" or "vs <baseline>" → [low, high]
    sequential: bool = True  # False: never asks for seeds (no bounds, not a per-seed outcome, not recorded)

    @property
    def decided(self) -> bool:
        return self.verdict not in UNDECIDED

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "cells": [list(c) for c in self.cells], "verdict": self.verdict,
                "reason": self.reason, "n": self.n, "intervals": self.intervals, "sequential": self.sequential}


def return_bounds(run: RunData, env: str) -> tuple[float, float] | None:
    """[low, high] of one episode's undiscounted return on ``env`` (its config in this run) from its
    TaskSpec, None without one: T·step reward (T = max_episode_steps) plus one terminal reward
    (goal, collision, trap) plus the timeout reward, each side taken at its extreme."""
    from pgbaselines.envs import make_env, task_spec_of

    config = next((cfg.get("env_config") for (e, _, _), cfg in sorted(run.planned.items()) if e == env), None)
    try:
        instance = make_env(env, config)
    except Exception:  # an env that cannot be built here (a plug-in not installed): no bounds
        return None
    try:
        spec = task_spec_of(instance)
    finally:
        instance.close()
    if spec is None:
        return None
    terminal = (spec.goal_reward, spec.collision_reward, spec.trap_reward, 0.0)
    steps = spec.max_episode_steps
    low = steps * min(spec.step_reward, 0.0) + min(terminal) + min(spec.timeout_reward, 0.0)
    high = steps * max(spec.step_reward, 0.0) + max(terminal) + max(spec.timeout_reward, 0.0)
    return float(low), float(high)


def claim_bounds(run: RunData, claim: Claim) -> tuple[tuple[float, float] | None, str]:
    """[low, high] of one seed's value of ``claim`` and where they come from; (None, why) if unknown."""
    if claim.bounds is not None:
        return claim.bounds, "the claim's bounds"
    low = high = 0.0
    for sign, names in ((1.0, claim.metric), (-1.0, claim.minus)):
        for name in names:
            if name.endswith("_rate"):
                part = (0.0, 1.0)
            elif name in RETURN_METRICS and (found := return_bounds(run, claim.env)) is not None:
                part = found
            else:
                return None, f"the bounds of {name!r} are not known (give the claim bounds = [low, high])"
            low, high = (low + part[0], high + part[1]) if sign > 0 else (low - part[1], high - part[0])
    if claim.of == "series" and claim.early is not None and claim.late is not None:  # late − early
        low, high = low - high, high - low
    return (low, high), "rates in [0, 1]" if claim.is_rate else "the env's TaskSpec"


def _ordered(values: pd.Series, order: Sequence[int]) -> pd.Series:
    """``values`` (indexed by seed) in the seed list's order, seeds outside it left out."""
    return values.reindex([s for s in order if s in values.index])


def _paired(x: pd.Series, y: pd.Series, order: Sequence[int], alpha: float) -> tuple[int, float, float]:
    """(pairs, low, high) of the CS of P(X > Y) over the seeds both arms have, in the list's order."""
    common = [s for s in order if s in x.index and s in y.index]
    if not common:
        return 0, 0.0, 1.0
    d = paired_statistic(x.reindex(common).to_numpy(), y.reindex(common).to_numpy())
    low, high = confidence_sequence(d, alpha, GRID)
    return len(common), float(low[-1]), float(high[-1])


def _claim_item(run: RunData, trials: pd.DataFrame, claim: Claim, order: Sequence[int],
                settings: SequentialConfig) -> Item:
    arms = (claim.baseline, *claim.than)
    cells = tuple((claim.env, b) for b in arms)
    base = {"id": claim.id, "kind": "claim", "cells": cells}
    if claim.of == "baseline_info":
        return Item(**base, verdict="inconclusive", sequential=False,
                    reason="a figure the baseline records once, not an outcome per seed: the fixed-n verdict stands")
    try:
        values = {b: _ordered(claim_values_by_seed(run, trials, claim, b)[0], order) for b in arms}
    except NotRecorded as missing:
        return Item(**base, verdict="inconclusive", reason=f"not recorded: {missing}", sequential=False)
    if claim.is_relation:
        alpha = settings.alpha / len(claim.than)  # Bonferroni over a best claim's comparisons
        found = {o: _paired(values[claim.baseline], values[o], order, alpha) for o in claim.than}
        intervals = {f"vs {o}": [lo, hi] for o, (_, lo, hi) in found.items()}
        verdict, reason = relation_verdict({o: (lo, hi) for o, (_, lo, hi) in found.items()},
                                           settings.equivalence_band)
        return Item(**base, verdict=verdict, reason=reason, n=min(n for n, _, _ in found.values()),
                    intervals=intervals)
    bounds, source = claim_bounds(run, claim)
    if bounds is None:
        return Item(**base, verdict="inconclusive", reason=source, sequential=False)
    x = values[claim.baseline].to_numpy(np.float64)
    try:
        low_seq, high_seq = mean_sequence(x, bounds, settings.alpha)
    except ValueError as err:
        return Item(**base, verdict="inconclusive", sequential=False, reason=f"{err} ({source})")
    low, high = float(low_seq[-1]), float(high_seq[-1])
    if claim.kind == "value":
        verdict, reason = value_verdict(low, high, (claim.value - claim.tolerance, claim.value + claim.tolerance),
                                        claim.max_half_width)
    else:
        verdict, reason = bound_verdict(low, high, claim.value, below=claim.kind == "below")
    return Item(**base, verdict=verdict, reason=f"{reason}; bounds [{bounds[0]:g}, {bounds[1]:g}] from {source}",
                n=len(x), intervals={"mean": [low, high]})


def comparison_items(trials: pd.DataFrame, envs: Sequence[str], baselines: Sequence[str], order: Sequence[int],
                     settings: SequentialConfig) -> list[Item]:
    """Each baseline against ``vpi`` on each of ``POI_METRICS``, per env (none without vpi)."""
    if REFERENCE not in baselines:
        return []
    out = []
    for env in envs:
        rows = trials[trials["env"] == env] if len(trials) else trials
        for name in baselines:
            if name == REFERENCE:
                continue
            for key, metric in POI_METRICS.items():
                arms = [rows[rows["baseline"] == b].set_index("seed")[metric].astype(np.float64).dropna()
                        if len(rows) else pd.Series(dtype=np.float64) for b in (name, REFERENCE)]
                n, low, high = _paired(arms[0], arms[1], order, settings.alpha)
                verdict = str(comparison_verdicts(low, high, settings.equivalence_band)) if n else "undecided"
                band = settings.equivalence_band
                out.append(Item(
                    id=f"{env.removeprefix('pgbaselines/')}: {name} vs {REFERENCE} ({key})", kind="comparison",
                    cells=((env, name), (env, REFERENCE)), verdict=verdict, n=n,
                    intervals={f"vs {REFERENCE}": [low, high]},
                    reason=(f"P({name} > {REFERENCE}) in [{low:.3f}, {high:.3f}] over {n} seed pair(s); "
                            f"equivalence band [{band[0]:g}, {band[1]:g}]")))
    return out


def look_items(run: RunData, trials: pd.DataFrame, order: Sequence[int], settings: SequentialConfig) -> list[Item]:
    """Every claim (declaration order), then every comparison, at this look. ``trials``:
    trials.csv's rows of the seeds that count; ``order``: the seed list (the pairing's order)."""
    claims = parse_claims(run.document, run.envs, run.baselines)
    items = [_claim_item(run, trials, c, order, settings) for c in claims]
    return items + comparison_items(trials, run.envs, run.baselines, order, settings)


def needed_cells(items: Sequence[Item], counts: dict[tuple[str, str], int], round_size: int,
                 cap: int) -> tuple[dict[tuple[str, str], int], set[str]]:
    """The seeds per cell of the next round, and the ids of the items that are undecided at the cap.
    Each undecided sequential item asks for its arms' smallest count + ``round_size`` (paired arms
    grow together), at most ``cap``; a cell gets the most any item asks of it."""
    targets = dict(counts)
    capped = set()
    for item in items:
        if item.decided or not item.sequential:
            continue
        have = min(counts.get(c, 0) for c in item.cells)
        if have >= cap:
            capped.add(item.id)
            continue
        want = min(have + round_size, cap)
        for c in item.cells:
            targets[c] = max(targets.get(c, 0), want)
    return targets, capped


def half_width(item: dict[str, Any]) -> float:
    """The widest half-width of an item's intervals (a look's JSON form), NaN without one."""
    widths = [(hi - lo) / 2 for lo, hi in item.get("intervals", {}).values()]
    return max(widths) if widths else math.nan
