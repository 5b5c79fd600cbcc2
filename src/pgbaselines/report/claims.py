"""Verdicts on the claims an experiment declares (``[[claim]]``, ``pgbaselines.run.claims``).

Any experiment that declares claims gets them checked; nothing here knows an experiment, an env
or a baseline by name. Every verdict is one of three, decided by a stated rule from our
numbers over the seeds that count (``[[excluded_seeds]]`` never do):

- ``value`` — the paper's number v (± its tolerance t, for numbers read off a curve) against the
  95 % CI of our mean over seeds: *disagrees* when the CI misses [v − t, v + t]; *agrees* when it
  meets it **and** its half-width is at most the claim's ``max_half_width`` (0.1 for a rate unless
  the claim says otherwise), i.e. the interval is narrow enough to have excluded a value that
  much away; otherwise *inconclusive* (too wide).
- ``below`` / ``above`` — a bound the paper implies (e.g. 1 − success − trap): *agrees* when the CI
  lies entirely on the claimed side, *disagrees* when it lies entirely on the other, else
  *inconclusive*.
- ``greater`` / ``best`` — a relation between baselines, decided by the probability of
  improvement P(X > Y) over pairs of seeds with its 95 % CI: *agrees* when every CI lies above
  0.5, *disagrees* when one lies below it, else *inconclusive*. Means alone never decide.

A claim whose data the run did not record (a missing series, acceptance figure or cell, a run
shorter than the claim's window) is *inconclusive*, saying what is missing; so is one with fewer
than ``MIN_SEEDS`` seeds, whose bootstrap interval means little. Beside each relation the
seeds per arm at which it would be decided with 80 % power (``pgbaselines.report.power``); beside
a value claim the seeds at which its CI would meet the width rule, beside a bound those at which
the CI would clear the bound if the mean stayed where it is (both: half-width ∝ 1/√n).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pgbaselines.report.load import RunData, series
from pgbaselines.report.power import needed_text, seeds_needed
from pgbaselines.report.stats import PUBLICATION_REPS, Estimate, column_estimates, probability_of_improvement
from pgbaselines.run.claims import Claim, parse_claims

MIN_SEEDS = 5  # fewer values than this: no verdict other than inconclusive
VERDICTS = ("agrees", "disagrees", "inconclusive")


@dataclass(frozen=True)
class ClaimCheck:
    """One claim with our number, the verdict and the sentence that explains it."""

    id: str
    env: str
    claim: str  # the paper's words
    source: str
    paper: str
    ours: str
    verdict: str  # one of VERDICTS
    sentence: str
    n: str = "–"  # seeds behind our number
    decide_at: str = "–"  # seeds per arm for a decision (relations) or for the width rule (values)


class NotRecorded(Exception):
    """The run lacks what a claim reads; the message says what."""


def _fmt(x: float, rate: bool) -> str:
    if not math.isfinite(x):
        return "n/a"
    if rate:
        return f"{x:.2f}"
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"


def _fmt_est(e: Estimate, rate: bool) -> str:
    return f"{_fmt(e.value, rate)} [{_fmt(e.low, rate)}, {_fmt(e.high, rate)}]"


def quantity_label(claim: Claim) -> str:
    text = " + ".join(claim.metric) + "".join(f" − {m}" for m in claim.minus)
    if claim.of != "series":
        return text
    if claim.iterations:
        return f"{text}, iterations {claim.iterations[0]}–{claim.iterations[1]}"
    parts = [f"{w} {getattr(claim, w):.0%}" for w in ("early", "late") if getattr(claim, w) is not None]
    return f"{text}, " + ("late − early" if len(parts) == 2 else parts[0]) + (
        f" ({', '.join(parts)} of the iterations)" if len(parts) == 2 else " of the iterations")


# ---- per-seed values -----------------------------------------------------------------------------
def _final_values(trials: pd.DataFrame, claim: Claim, baseline: str) -> pd.Series:
    rows = trials[(trials["env"] == claim.env) & (trials["baseline"] == baseline)].sort_values("seed")
    for name in (*claim.metric, *claim.minus):
        if name not in rows.columns:
            raise NotRecorded(f"trials.csv has no column {name!r}")
    total = sum(rows[m].to_numpy(np.float64) for m in claim.metric)
    for m in claim.minus:
        total = total - rows[m].to_numpy(np.float64)
    return pd.Series(np.asarray(total, dtype=np.float64), index=rows["seed"].to_numpy(), dtype=np.float64)


def _series_values(run: RunData, claim: Claim, baseline: str) -> tuple[pd.Series, str]:
    trials = run.complete_trials(claim.env, baseline)
    tables = []
    for name, sign in [(m, 1.0) for m in claim.metric] + [(m, -1.0) for m in claim.minus]:
        table = series(trials, name, "eval" if name.startswith("eval/") else "progress")
        if table.empty:
            raise NotRecorded(f"no trial recorded the series {name!r}")
        tables.append(sign * table)
    total = tables[0]
    for t in tables[1:]:
        total = total.add(t)  # NaN where a part is missing: that iteration has no value
    last = int(total.index.max())
    if claim.iterations:
        first, end = claim.iterations
        if last < end:
            raise NotRecorded(f"the run stops at iteration {last} < {end}")
        return total.loc[(total.index >= first) & (total.index <= end)].mean(axis=0).astype(np.float64), ""
    windows = {}
    for key in ("early", "late"):
        fraction = getattr(claim, key)
        if fraction is None:
            continue
        k = max(1, math.ceil(fraction * last))
        rows = total.index <= k if key == "early" else total.index > last - k
        windows[key] = (total.loc[rows].mean(axis=0), k)
    note = "; ".join(f"{key}: {'first' if key == 'early' else 'last'} {k} of {last} iterations"
                     for key, (_, k) in windows.items())
    if len(windows) == 2:
        return (windows["late"][0] - windows["early"][0]).astype(np.float64), note
    (values, _), = windows.values()
    return values.astype(np.float64), note


def _info_values(run: RunData, claim: Claim, baseline: str) -> pd.Series:
    values, seeds = [], []
    for t in run.complete_trials(claim.env, baseline):
        seeds.append(t.seed)
        info = (t.result or {}).get("baseline_info") or {}
        total = 0.0
        for name, sign in [(m, 1.0) for m in claim.metric] + [(m, -1.0) for m in claim.minus]:
            value = info.get(name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise NotRecorded(f"the trials' baseline_info has no figure {name!r}")
            total += sign * float(value)
        values.append(total)
    return pd.Series(values, index=seeds, dtype=np.float64)


def claim_values(run: RunData, trials: pd.DataFrame, claim: Claim, baseline: str) -> tuple[np.ndarray, str]:
    """Per-seed values of ``claim``'s quantity for ``baseline`` (finite ones, seed order) and a
    note on the window used; raises ``NotRecorded``."""
    values, note = claim_values_by_seed(run, trials, claim, baseline)
    return values.to_numpy(np.float64), note


def claim_values_by_seed(run: RunData, trials: pd.DataFrame, claim: Claim, baseline: str) -> tuple[pd.Series, str]:
    """``claim_values`` as a Series indexed by seed (ascending)."""
    note = ""
    if claim.of == "final":
        values = _final_values(trials, claim, baseline)
    elif claim.of == "series":
        values, note = _series_values(run, claim, baseline)
    else:
        values = _info_values(run, claim, baseline)
    if not len(values):
        raise NotRecorded(f"the run has no complete {baseline} trials on {claim.env} that count")
    values = values.sort_index()
    finite = values[np.isfinite(values.to_numpy(np.float64))]
    if len(finite) < len(values):
        note = "; ".join(filter(None, [note, f"{len(values) - len(finite)} seed(s) without a value left out"]))
    if not len(finite):
        raise NotRecorded(f"no {baseline} seed has a value of {quantity_label(claim)}")
    return finite, note


# ---- verdicts ------------------------------------------------------------------------------------
def paper_text(claim: Claim) -> str:
    rate = claim.is_rate
    if claim.kind == "value":
        tol = f" ± {_fmt(claim.tolerance, rate)}" if claim.tolerance else ""
        return f"{_fmt(claim.value, rate)}{tol}"
    if claim.kind == "below":
        return f"< {_fmt(claim.value, rate)}"
    if claim.kind == "above":
        return f"> {_fmt(claim.value, rate)}"
    if claim.kind == "greater":
        return f"{claim.baseline} > {claim.than[0]}"
    return f"{claim.baseline} best of {', '.join((claim.baseline, *claim.than))}"


def _single(claim: Claim, values: np.ndarray, note: str, reps: int, seed: int) -> tuple[str, str, str, str]:
    """(ours, verdict, sentence, decide_at) of a value / below / above claim."""
    rate = claim.is_rate
    est = column_estimates(values[:, None], reps=reps, seed=seed)[0][0]
    ours = _fmt_est(est, rate) + (f" ({note})" if note else "")
    shared = len(np.unique(values)) == 1 and claim.of == "baseline_info"
    n = len(values)
    if n < MIN_SEEDS and not shared:
        return ours, "inconclusive", f"Inconclusive: {n} seed(s) < {MIN_SEEDS}, too few for an interval.", "–"
    where = f"our 95 % CI {_fmt_est(est, rate)}"
    if shared:
        where = f"the figure {_fmt(est.value, rate)}, the same in all {n} trial(s) (one shared value, no spread)"
    v = claim.value
    if claim.kind == "value":
        lo, hi = v - claim.tolerance, v + claim.tolerance
        half = (est.high - est.low) / 2
        target = f"the paper's {paper_text(claim)}"
        need = n if half <= claim.max_half_width else math.ceil(n * (half / claim.max_half_width) ** 2)
        decide = f"{need} ✓" if need <= n else str(need)
        if est.high < lo or est.low > hi:
            side = "above" if lo > est.high else "below"
            return ours, "disagrees", f"Disagrees: {target} lies {side} {where}.", decide
        if half <= claim.max_half_width:
            return ours, "agrees", (f"Agrees: {where} meets {target} and its half-width {_fmt(half, rate)} is "
                                    f"within the rule's {_fmt(claim.max_half_width, rate)}."), decide
        return ours, "inconclusive", (f"Inconclusive: {where} meets {target} but its half-width {_fmt(half, rate)} "
                                      f"exceeds the rule's {_fmt(claim.max_half_width, rate)}: too wide to have "
                                      "excluded a different value."), decide
    bound = _fmt(v, rate)
    below = claim.kind == "below"
    half, gap = (est.high - est.low) / 2, abs(est.value - v)
    need = n if half < gap else (math.ceil(n * (half / gap) ** 2) if gap > 0 else None)
    decide = "–" if shared or need is None else (f"{need} ✓" if need <= n else str(need))
    if (est.high < v) if below else (est.low > v):
        return ours, "agrees", f"Agrees: {where} lies entirely {claim.kind} {bound}.", decide
    if (est.low >= v) if below else (est.high <= v):
        return ours, "disagrees", f"Disagrees: {where} lies entirely {'above' if below else 'below'} {bound}.", decide
    return ours, "inconclusive", f"Inconclusive: {where} contains {bound}.", decide


def _relation(claim: Claim, values: dict[str, np.ndarray], reps: int, seed: int) -> tuple[str, str, str, str]:
    """(ours, verdict, sentence, decide_at) of a greater / best claim."""
    x = values[claim.baseline]
    pois = {o: probability_of_improvement(x, values[o], reps=reps, seed=seed) for o in claim.than}
    ours = "; ".join(f"P({claim.baseline} > {o}) = {e.value:.2f} [{e.low:.2f}, {e.high:.2f}]" for o, e in pois.items())
    n = min(len(v) for v in values.values())
    decide = ", ".join(f"{o}: {needed_text(seeds_needed(x, values[o], seed=seed), n)}" for o in claim.than)
    if n < MIN_SEEDS:
        return ours, "inconclusive", f"Inconclusive: {n} seed(s) < {MIN_SEEDS} in an arm, too few.", decide
    below = [o for o, e in pois.items() if e.high < 0.5]
    if below:
        return ours, "disagrees", f"Disagrees: P({claim.baseline} > {', '.join(below)}) has its CI below 0.5.", decide
    if all(e.low > 0.5 for e in pois.values()):
        return ours, "agrees", "Agrees: every probability of improvement has its CI above 0.5.", decide
    return ours, "inconclusive", "Inconclusive: a probability of improvement has a CI containing 0.5.", decide


def check_claim(run: RunData, trials: pd.DataFrame, claim: Claim, reps: int = PUBLICATION_REPS,
                seed: int = 0) -> ClaimCheck:
    base = {"id": claim.id, "env": claim.env, "claim": claim.text, "source": claim.source,
            "paper": paper_text(claim)}
    arms = (claim.baseline, *claim.than)
    try:
        found = {b: claim_values(run, trials, claim, b) for b in arms}
    except NotRecorded as missing:
        return ClaimCheck(**base, ours="not recorded", verdict="inconclusive",
                          sentence=f"Inconclusive, not recorded: {missing} ({quantity_label(claim)}).")
    values = {b: v for b, (v, _) in found.items()}
    n = ", ".join(f"{len(v)}" for v in values.values())
    if claim.is_relation:
        ours, verdict, sentence, decide = _relation(claim, values, reps, seed)
        notes = "; ".join(dict.fromkeys(note for _, note in found.values() if note))
        ours += f" ({quantity_label(claim)}{'; ' + notes if notes else ''})"
    else:
        (v, note), = found.values()
        ours, verdict, sentence, decide = _single(claim, v, note, reps, seed)
    return ClaimCheck(**base, ours=ours, verdict=verdict, sentence=sentence, n=n, decide_at=decide)


def check_claims(run: RunData, trials: pd.DataFrame, reps: int = PUBLICATION_REPS, seed: int = 0) -> list[ClaimCheck]:
    """Every claim the run's experiment declares, in its order (empty when it declares none).
    ``trials``: trials.csv's rows of the seeds that count."""
    claims = parse_claims(run.document, run.envs, run.baselines)
    return [check_claim(run, trials, c, reps, seed) for c in claims]


def claimed_rates(run: RunData) -> dict[str, dict[tuple[str, str], float]]:
    """{env: {(baseline, rate): value}} of the claimed final rates, for the outcome bar charts."""
    out: dict[str, dict[tuple[str, str], float]] = {}
    for c in parse_claims(run.document, run.envs, run.baselines):
        if c.kind == "value" and c.of == "final" and len(c.metric) == 1 and not c.minus and c.is_rate:
            out.setdefault(c.env, {})[(c.baseline, c.metric[0])] = c.value
    return out


def claimed_returns(run: RunData) -> dict[str, list[tuple[float, str]]]:
    """{env: [(return, label)]} of claimed training returns, for the learning curves' return panel."""
    out: dict[str, list[tuple[float, str]]] = {}
    for c in parse_claims(run.document, run.envs, run.baselines):
        training = (c.metric == ("final_training_return",)
                    or (c.of == "series" and c.metric == ("rollout/episode_return",)))
        if c.kind == "value" and training and not c.minus:
            out.setdefault(c.env, []).append((c.value, f"paper: {c.baseline} ≈ {c.value:.0f} ({c.source})"))
    return out
