"""The confidence sequences of ``run --until-decided``: hand-computed bets and stopping points,
and simulations of the stopping rule with many looks (all-or-nothing per-seed outcomes at the
paper grid's rates) — the anytime-valid rule keeps its error rate, a fixed-n Wald rule with the
same looks does not, and a known effect is found."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pgbaselines.report.sequential import (
    ALPHA,
    bound_verdict,
    comparison_verdicts,
    confidence_sequence,
    first_decided,
    mean_sequence,
    naive_wald,
    paired_statistic,
    plugin_bets,
    relation_verdict,
    to_unit,
    value_verdict,
)
from pgbaselines.report.sequential_claims import Item, needed_cells

STUDIES = 600  # simulated studies per scenario
SEEDS = 300  # seeds per arm at the cap
LOOKS = np.arange(4, SEEDS, 5)  # a look every 5 seeds: 60 looks
SIM_GRID = 101  # coarser grid of candidate means in the simulations (wider, so still valid)


def _tolerance(rate: float, n: int = STUDIES) -> float:
    """Three binomial standard errors of a simulated rate."""
    return 3.0 * math.sqrt(rate * (1.0 - rate) / n)


def test_plugin_bets_by_hand():
    lam = plugin_bets(np.array([1.0, 0.0]), alpha=0.05)
    c = 2.0 * math.log(2.0 / 0.05)
    mu1 = (0.5 + 1.0) / 2.0
    var1 = (0.25 + (1.0 - mu1) ** 2) / 2.0
    assert lam[0] == pytest.approx(math.sqrt(c / (0.25 * 1 * math.log(2.0))))
    assert lam[1] == pytest.approx(math.sqrt(c / (var1 * 2 * math.log(3.0))))


def test_all_zeros_clear_one_half_at_the_tenth_value():
    # at m = ½ the bet on "below" is capped at c/(1 − m) = 1, each zero multiplies its capital by
    # 1 + ½ = 1.5 and the hedge halves it: ½ · 1.5^n ≥ 1/α = 20 first at n = 10
    low, high = confidence_sequence(np.zeros(12), alpha=0.05)
    assert high[8] >= 0.5 > high[9]
    assert np.all(np.diff(high) <= 0) and np.all(low == 0.0)  # the running intersection only shrinks


def test_mean_sequence_maps_bounds_and_refuses_values_outside():
    low, high = mean_sequence(np.full(40, 500.0), (-400.0, 1000.0))
    assert -400 <= low[-1] <= 500 <= high[-1] <= 1000 and high[-1] - low[-1] < 300
    with pytest.raises(ValueError, match="outside the bounds"):
        to_unit(np.array([1.5]), (0.0, 1.0))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        confidence_sequence(np.array([2.0]))


@pytest.mark.parametrize(("low", "high", "verdict"), [
    (0.51, 0.9, "better"), (0.1, 0.49, "worse"), (0.46, 0.54, "equivalent"), (0.45, 0.55, "equivalent"),
    (0.44, 0.54, "undecided"), (0.3, 0.7, "undecided")])
def test_comparison_verdicts(low, high, verdict):
    assert str(comparison_verdicts(low, high, (0.45, 0.55))) == verdict


def test_claim_verdicts_by_rule():
    assert value_verdict(0.2, 0.3, (0.35, 0.4), 0.1)[0] == "disagrees"
    assert value_verdict(0.3, 0.45, (0.35, 0.4), 0.1)[0] == "agrees"
    assert value_verdict(0.1, 0.6, (0.35, 0.4), 0.1)[0] == "inconclusive"
    assert bound_verdict(0.0, 0.1, 0.11, below=True)[0] == "agrees"
    assert bound_verdict(0.2, 0.3, 0.11, below=True)[0] == "disagrees"
    assert bound_verdict(0.05, 0.3, 0.11, below=False)[0] == "inconclusive"
    assert relation_verdict({"vpi": (0.6, 0.9), "stein": (0.55, 0.8)}, (0.45, 0.55))[0] == "agrees"
    assert relation_verdict({"vpi": (0.6, 0.9), "stein": (0.46, 0.54)}, (0.45, 0.55))[0] == "disagrees"
    assert relation_verdict({"vpi": (0.4, 0.9)}, (0.45, 0.55))[0] == "inconclusive"


def _paired_outcomes(p_x: float, p_y: float, seed: int) -> np.ndarray:
    """d of STUDIES × SEEDS simulated seed pairs of all-or-nothing outcomes (Bernoulli rates)."""
    rng = np.random.default_rng(seed)
    x = rng.random((STUDIES, SEEDS)) < p_x
    y = rng.random((STUDIES, SEEDS)) < p_y
    return paired_statistic(x, y)


def _decisions(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The verdict each study stops with: the first decided look's (decisions are kept), else undecided."""
    verdicts = comparison_verdicts(low[:, LOOKS], high[:, LOOKS])
    first = first_decided(verdicts)
    return np.where(first >= 0, verdicts[np.arange(len(first)), np.maximum(first, 0)], "undecided")


@pytest.mark.parametrize("rate", [0.26, 0.33, 0.9])
def test_under_the_null_the_stopping_rule_keeps_its_error_rate(rate):
    d = _paired_outcomes(rate, rate, seed=int(rate * 100))
    low, high = confidence_sequence(d, ALPHA, SIM_GRID)
    wrong = np.isin(_decisions(low, high), ["better", "worse"]).mean()  # equal rates: any direction is an error
    assert wrong <= ALPHA + _tolerance(ALPHA)


def test_a_value_claim_at_the_true_rate_is_seldom_refuted():
    rng = np.random.default_rng(7)
    x = (rng.random((STUDIES, SEEDS)) < 0.26).astype(float)
    low, high = confidence_sequence(x, ALPHA, SIM_GRID)
    missed = ((low[:, LOOKS] > 0.26) | (high[:, LOOKS] < 0.26)).any(axis=1).mean()  # "disagrees" at any look
    assert missed <= ALPHA + _tolerance(ALPHA)


def test_a_fixed_n_interval_looked_at_every_round_exceeds_its_error_rate():
    d = _paired_outcomes(0.26, 0.26, seed=3)
    low, high = naive_wald(d)
    wrong = np.isin(_decisions(low, high), ["better", "worse"]).mean()
    assert wrong > ALPHA + _tolerance(ALPHA)  # the same looks, a fixed-n 95 % CI: far above 5 %


def test_a_known_effect_is_found_and_a_small_one_goes_the_right_way():
    low, high = confidence_sequence(_paired_outcomes(0.6, 0.2, seed=11), ALPHA, SIM_GRID)
    found = _decisions(low, high)
    assert (found == "better").mean() >= 0.95 and not np.isin(found, ["worse"]).any()
    low, high = confidence_sequence(_paired_outcomes(0.26, 0.33, seed=12), ALPHA, SIM_GRID)
    small = _decisions(low, high)
    assert (small == "better").mean() <= ALPHA + _tolerance(ALPHA)  # 0.26 < 0.33: "better" is an error


def test_needed_cells_grow_paired_arms_together_and_stop_at_the_cap():
    a, b, c = ("E", "oc"), ("E", "vpi"), ("E", "stein")
    items = [Item("rel", "claim", (a, b), "inconclusive", ""), Item("done", "claim", (c,), "agrees", ""),
             Item("info", "claim", (c,), "inconclusive", "", sequential=False)]
    targets, capped = needed_cells(items, {a: 20, b: 50, c: 10}, round_size=10, cap=60)
    assert targets == {a: 30, b: 50, c: 10} and not capped
    targets, capped = needed_cells(items, {a: 60, b: 60, c: 10}, round_size=10, cap=60)
    assert targets == {a: 60, b: 60, c: 10} and capped == {"rel"}


def _run_of(claims: list[dict]) -> object:
    from pathlib import Path

    from pgbaselines.report.load import RunData

    doc = {"name": "t", "envs": ["pgbaselines/CarNav-v1"], "baselines": ["vpi", "oc"], "claim": claims}
    return RunData(run_dir=Path("."), document=doc, run_info={}, name="t", description="", envs=tuple(doc["envs"]),
                   baselines=("vpi", "oc"), seeds=(0,), planned={}, trials=[])


def _claim(**keys: object) -> object:
    from pgbaselines.run.claims import parse_claim

    table = {"id": "c", "kind": "above", "env": "pgbaselines/CarNav-v1", "baseline": "vpi", "metric": "success_rate",
             "value": 0.0, "source": "s", "text": "t", **keys}
    return parse_claim(table, "[[claim]] #1", ["pgbaselines/CarNav-v1"], ["vpi", "oc"])


@pytest.mark.parametrize(("keys", "bounds"), [
    ({}, (0.0, 1.0)),
    ({"metric": ["collision_rate", "timeout_rate"]}, (0.0, 2.0)),
    ({"metric": "trap_rate", "minus": "success_rate"}, (-1.0, 1.0)),
    ({"of": "series", "metric": "rollout/outcome_success_rate", "early": 0.1, "late": 0.1}, (-1.0, 1.0)),
    # CarNav: 300 steps of reward 0, one terminal reward in {+1000, −400}, a timeout penalty of −400
    ({"metric": "final_training_return"}, (-800.0, 1000.0)),
    ({"metric": "final_training_return", "bounds": [-400, 1000]}, (-400.0, 1000.0)),
    ({"of": "series", "metric": "advantage/p95", "early": 0.1}, None),
])
def test_claim_bounds_from_rates_the_task_spec_or_the_claim(keys, bounds):
    from pgbaselines.report.sequential_claims import claim_bounds

    found, source = claim_bounds(_run_of([]), _claim(**keys))
    assert found == bounds, source
    if bounds is None:
        assert "give the claim bounds" in source


@pytest.mark.parametrize(("bounds", "message"), [
    ([1, 0], "low < high"), ([0], "two finite numbers"), ([0, "x"], "two finite numbers"), ([0, math.inf], "finite")])
def test_bad_claim_bounds_are_one_line(bounds, message):
    from pgbaselines.core.config_tools import ConfigError

    with pytest.raises(ConfigError, match=message):
        _claim(bounds=bounds)


def test_comparisons_pair_seeds_in_the_list_order():
    import pandas as pd

    from pgbaselines.report.sequential_claims import comparison_items
    from pgbaselines.run.claims import SequentialConfig

    seeds = list(range(60))
    rows = [{"env": "E", "baseline": b, "seed": s, "success_rate": float(b == "oc" or s % 10 == 0),
             "final_return": 0.0} for b in ("vpi", "oc") for s in seeds]
    items = comparison_items(pd.DataFrame(rows), ["E"], ["vpi", "oc"], seeds, SequentialConfig())
    success, ret = items
    assert success.verdict == "better" and success.n == 60 and success.cells == (("E", "oc"), ("E", "vpi"))
    # every pair tied: d = ½ for all 60 seeds; the interval narrows around ½ but not yet into the band
    low, high = ret.intervals["vs vpi"]
    assert ret.verdict == "undecided" and low < 0.45 < 0.5 < 0.55 < high
    shorter = comparison_items(pd.DataFrame(rows), ["E"], ["vpi", "oc"], seeds[:8], SequentialConfig())
    assert shorter[0].n == 8  # only the seeds of the list count, in its order


def _driver_stops(low: np.ndarray, high: np.ndarray, first: int = 5, round_size: int = 5) -> tuple[np.ndarray, ...]:
    """Each simulated study run through the driver's own rule (``needed_cells``): start at ``first``
    seeds per arm, look, add ``round_size`` to both arms while undecided, stop at the cap. The CS at
    n seeds depends on the first n only (running intersection), so it is read off the full path.
    Returns the verdict each study stops with and its seeds per arm."""
    arms = (("E", "x"), ("E", "y"))
    verdicts, seeds = [], []
    for path in comparison_verdicts(low, high):  # the verdict at every n, all studies at once
        counts = dict.fromkeys(arms, first)
        while True:
            n = counts[arms[0]]
            verdict = str(path[n - 1])
            following, _ = needed_cells([Item("c", "comparison", arms, verdict, "")], counts, round_size, SEEDS)
            if following == counts:
                break
            counts = following
        verdicts.append(verdict)
        seeds.append(n)
    return np.array(verdicts), np.array(seeds)


def test_the_drivers_stopping_rule_keeps_its_error_rate_and_stops_early_on_an_effect():
    low, high = confidence_sequence(_paired_outcomes(0.33, 0.33, seed=21), ALPHA, SIM_GRID)
    verdicts, seeds = _driver_stops(low, high)
    assert np.isin(verdicts, ["better", "worse"]).mean() <= ALPHA + _tolerance(ALPHA)
    assert (seeds[verdicts == "undecided"] == SEEDS).all()  # undecided studies ran to the cap
    low, high = confidence_sequence(_paired_outcomes(0.6, 0.2, seed=22), ALPHA, SIM_GRID)
    verdicts, seeds = _driver_stops(low, high)
    assert (verdicts == "better").mean() >= 0.95 and np.median(seeds) <= 60  # decided long before the cap
