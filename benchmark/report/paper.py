"""The paper's reported numbers and whether our run agrees, computed from our numbers.

Only the experiment named ``paper`` is compared (its grid and budget follow the paper). Each
claim states what the paper reports, where, and the rule that decides agreement:

- a number from the paper's table (QuadTrap Table II) agrees when it lies inside our 95 %
  bootstrap CI of the same quantity;
- a number read off a curve ("≈ 800") agrees when our CI overlaps the paper's value ± a stated
  tolerance (10 % of a return, 0.05 of a rate), because the paper gives it only approximately;
- "plain PPO struggles" agrees when vpi's success-rate CI lies entirely below oc's;
- "OC is best on return" agrees when oc has the highest mean final training return of the run's
  baselines, and *clearly* agrees when also P(oc > b) has its CI above 0.5 for every other b.

The sentences are generated from these rules and our numbers; nothing here is a typed-in verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pgbaselines.report.analysis import CellSummary
from pgbaselines.report.load import RunData, TrialData, series
from pgbaselines.report.stats import PUBLICATION_REPS, Estimate, column_estimates, probability_of_improvement

PAPER_EXPERIMENT = "paper"
CAR = "pgbaselines/CarNav-v1"
QUAD = "pgbaselines/QuadTrap-v1"
CAR_RETURN_ITERATION = 300  # "At 300 iterations the reward stabilizes around 800"
RETURN_WINDOW = 10  # iterations averaged per seed around a curve read-off


@dataclass(frozen=True)
class ValueClaim:
    """The paper reports ``value`` (± ``tolerance``) for ``baseline``'s ``metric`` on ``env``."""

    env: str
    baseline: str
    metric: str  # a SUMMARY_METRICS name, or "training_return_at_300"
    value: float
    tolerance: float
    text: str
    source: str


VALUE_CLAIMS = (
    ValueClaim(QUAD, "vpi", "success_rate", 0.13, 0.0, "PPO w/o OC baseline: success rate 0.13", "Table II"),
    ValueClaim(QUAD, "vpi", "trap_rate", 0.65, 0.0, "PPO w/o OC baseline: trap rate 0.65", "Table II"),
    ValueClaim(QUAD, "oc", "success_rate", 0.87, 0.0, "PPO w/ OC baseline: success rate 0.87", "Table II"),
    ValueClaim(QUAD, "oc", "trap_rate", 0.02, 0.0, "PPO w/ OC baseline: trap rate 0.02", "Table II"),
    ValueClaim(QUAD, "oc", "final_training_return", 900.0, 90.0,
               "with OC the final cumulative reward stabilizes at around 900", "Fig. 6 text"),
    ValueClaim(CAR, "oc", "success_rate", 1.0, 0.05, "with OC the success rate is around 100 %", "Fig. 7 (ablation)"),
    ValueClaim(CAR, "oc", "training_return_at_300", 800.0, 80.0,
               "with OC the reward stabilizes around 800 at 300 iterations", "Fig. 3 text"),
)


@dataclass(frozen=True)
class ClaimCheck:
    """One paper claim with our number and the verdict sentence."""

    env: str
    claim: str
    source: str
    paper: str
    ours: str
    verdict: str  # "agrees" | "clearly agrees" | "disagrees" | "cannot check"
    sentence: str


def _fmt(x: float, metric: str) -> str:
    if math.isnan(x):
        return "n/a"
    return f"{x:.2f}" if metric.endswith("_rate") else f"{x:.0f}"


def _fmt_est(e: Estimate, metric: str) -> str:
    return f"{_fmt(e.value, metric)} [{_fmt(e.low, metric)}, {_fmt(e.high, metric)}]"


def paper_points(claims: tuple[ValueClaim, ...] = VALUE_CLAIMS) -> dict[str, dict[tuple[str, str], float]]:
    """{env: {(baseline, rate): value}} of the paper's rates, for the outcome bar charts."""
    out: dict[str, dict[tuple[str, str], float]] = {}
    for c in claims:
        if c.metric.endswith("_rate"):
            out.setdefault(c.env, {})[(c.baseline, c.metric)] = c.value
    return out


def paper_returns(claims: tuple[ValueClaim, ...] = VALUE_CLAIMS) -> dict[str, list[tuple[float, str]]]:
    """{env: [(return, label)]} of the paper's read-off training returns, for the learning curves."""
    out: dict[str, list[tuple[float, str]]] = {}
    for c in claims:
        if not c.metric.endswith("_rate"):
            out.setdefault(c.env, []).append((c.value, f"paper: {c.baseline} ≈ {c.value:.0f} ({c.source})"))
    return out


def _return_at(trials: list[TrialData], iteration: int) -> tuple[np.ndarray, int]:
    """Per-seed mean training return over the ``RETURN_WINDOW`` iterations ending at
    ``iteration`` (or at the last iteration when the run is shorter); also the iteration used."""
    table = series(trials, "rollout/episode_return")
    if table.empty:
        return np.array([]), 0
    last = int(min(iteration, table.index.max()))
    window = table.loc[(table.index > last - RETURN_WINDOW) & (table.index <= last)]
    return window.mean(axis=0, skipna=True).to_numpy(dtype=np.float64), last


def _check_value(run: RunData, cells: dict[tuple[str, str], CellSummary], claim: ValueClaim,
                 reps: int, seed: int) -> ClaimCheck:
    paper = _fmt(claim.value, claim.metric)
    if claim.tolerance:
        paper += f" ± {_fmt(claim.tolerance, claim.metric)}"
    cell = cells.get((claim.env, claim.baseline))
    base = {"env": claim.env, "claim": claim.text, "source": claim.source, "paper": paper}
    if cell is None or not cell.n_trials:
        why = f"the run has no complete {claim.baseline} trials on {claim.env}"
        return ClaimCheck(**base, ours="n/a", verdict="cannot check", sentence=f"Cannot check: {why}.")
    note = ""
    if claim.metric == "training_return_at_300":
        values, used = _return_at(run.complete_trials(claim.env, claim.baseline), CAR_RETURN_ITERATION)
        if not values.size or not np.all(np.isfinite(values)):
            return ClaimCheck(**base, ours="n/a", verdict="cannot check",
                              sentence="Cannot check: no training returns recorded (no episode ended).")
        est = column_estimates(values[:, None], reps=reps, seed=seed)[0][0]
        metric = "final_training_return"
        note = f" (mean training return of iterations {max(1, used - RETURN_WINDOW + 1)}–{used})"
        if used < CAR_RETURN_ITERATION:
            ours = _fmt_est(est, metric) + note
            return ClaimCheck(**base, ours=ours, verdict="cannot check",
                              sentence=f"Cannot check: our run stops at iteration {used} < {CAR_RETURN_ITERATION}; "
                              f"there our value is {ours}.")
    else:
        est, metric = cell.mean[claim.metric], claim.metric
    ours = _fmt_est(est, metric)
    if math.isnan(est.value):
        return ClaimCheck(**base, ours=ours, verdict="cannot check", sentence="Cannot check: our value is missing.")
    lo, hi = claim.value - claim.tolerance, claim.value + claim.tolerance
    agrees = est.low <= hi and est.high >= lo
    where = "inside" if agrees else ("above" if claim.value - claim.tolerance > est.high else "below")
    target = f"the paper's {paper}"
    rule = "overlaps" if claim.tolerance else "contains"
    if agrees:
        sentence = f"Agrees: our 95 % CI {ours}{note} {rule} {target} (n = {cell.n_trials} seeds)."
    else:
        sentence = (f"Disagrees: the paper's {paper} lies {where} our 95 % CI {ours}{note} "
                    f"(n = {cell.n_trials} seeds).")
    return ClaimCheck(**base, ours=ours + note, verdict="agrees" if agrees else "disagrees", sentence=sentence)


def _check_struggles(cells: dict[tuple[str, str], CellSummary]) -> ClaimCheck:
    vpi, oc = cells.get((CAR, "vpi")), cells.get((CAR, "oc"))
    base = {"env": CAR, "claim": "plain PPO (vpi) struggles where OC succeeds", "source": "Fig. 7 (ablation)",
            "paper": "vpi far below oc"}
    if not vpi or not oc or not vpi.n_trials or not oc.n_trials:
        return ClaimCheck(**base, ours="n/a", verdict="cannot check",
                          sentence="Cannot check: the run needs complete vpi and oc trials on CarNav.")
    a, b = vpi.mean["success_rate"], oc.mean["success_rate"]
    ours = f"vpi {_fmt_est(a, 'success_rate')} vs oc {_fmt_est(b, 'success_rate')}"
    if a.high < b.low:
        return ClaimCheck(**base, ours=ours, verdict="agrees",
                          sentence=f"Agrees: vpi's success-rate CI lies entirely below oc's ({ours}).")
    return ClaimCheck(**base, ours=ours, verdict="disagrees",
                      sentence=f"Disagrees: vpi's and oc's success-rate CIs are not separated ({ours}).")


def _check_best(cells: dict[tuple[str, str], CellSummary], reps: int, seed: int) -> ClaimCheck:
    car = {c.baseline: c for (env, _), c in cells.items() if env == CAR and c.n_trials}
    base = {"env": CAR, "claim": "OC has the highest average episodic reward of vpi, stein, qprop, oc",
            "source": "Fig. (comparison)", "paper": "oc best"}
    if "oc" not in car or len(car) < 2:
        return ClaimCheck(**base, ours="n/a", verdict="cannot check",
                          sentence="Cannot check: the run needs complete oc trials and at least one other "
                          "baseline on CarNav.")
    metric = "final_training_return"
    means = {name: c.mean[metric].value for name, c in car.items()}
    if any(math.isnan(v) for v in means.values()):
        return ClaimCheck(**base, ours="n/a", verdict="cannot check",
                          sentence="Cannot check: a training return is missing.")
    ranking = sorted(means, key=lambda n: (-means[n], n))
    ours = ", ".join(f"{n} {means[n]:.0f}" for n in ranking)
    missing = sorted({"vpi", "stein", "qprop"} - set(car))
    note = f" (the run has no complete {', '.join(missing)} trials)" if missing else ""
    rivals = [n for n in ranking if n != "oc" and means[n] >= means["oc"]]
    if rivals:  # a tie is not "the highest"
        return ClaimCheck(**base, ours=ours, verdict="disagrees",
                          sentence=f"Disagrees: {', '.join(rivals)} reach(es) at least oc's mean final training "
                          f"return ({ours}){note}.")
    pois = {n: probability_of_improvement(car["oc"].values[metric], c.values[metric], reps=reps, seed=seed)
            for n, c in car.items() if n != "oc"}
    poi_text = "; ".join(f"P(oc > {n}) = {e.value:.2f} [{e.low:.2f}, {e.high:.2f}]" for n, e in sorted(pois.items()))
    if all(e.low > 0.5 for e in pois.values()):
        return ClaimCheck(**base, ours=ours, verdict="clearly agrees",
                          sentence=f"Clearly agrees: oc has the highest mean final training return ({ours}) and every "
                          f"probability of improvement has its CI above 0.5 ({poi_text}){note}.")
    return ClaimCheck(**base, ours=ours, verdict="agrees",
                      sentence=f"Agrees on the means only: oc has the highest mean final training return ({ours}), but "
                      f"not every probability of improvement has its CI above 0.5 ({poi_text}){note}.")


def check_claims(
    run: RunData, cells: list[CellSummary], reps: int = PUBLICATION_REPS, seed: int = 0
) -> list[ClaimCheck]:
    """Every claim of the paper checked against the run (empty unless the experiment is ``paper``)."""
    if run.name != PAPER_EXPERIMENT:
        return []
    by_key = {(c.env, c.baseline): c for c in cells}
    checks = [_check_value(run, by_key, claim, reps, seed) for claim in VALUE_CLAIMS]
    checks.append(_check_struggles(by_key))
    checks.append(_check_best(by_key, reps, seed))
    order = {QUAD: 0, CAR: 1}
    return sorted(checks, key=lambda c: order.get(c.env, 2))
