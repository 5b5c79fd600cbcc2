"""Anytime-valid confidence sequences for bounded outcomes, and the verdicts read off them.

A confidence sequence (CS) is a sequence of intervals C_1, C_2, … with P(∀t: μ ∈ C_t) ≥ 1 − α:
it covers the mean at every sample size at once, so it may be looked at after every round of
seeds, and seeds may be added because it is still wide, without the error rate growing (a fixed-n
confidence interval recomputed after each round does not have this property: its error rate grows
with the number of looks; ``naive_wald`` and the tests show it).

Construction — Waudby-Smith & Ramdas (2023), "Estimating means of bounded random variables by
betting", JRSS-B 86(1), §4 (hedged capital, Theorem 3) with the predictable plug-in bets of their
eq. (26) and the running intersection (their §4.3):

- data x_1, x_2, … in [0, 1], i.i.d. with mean μ, in a fixed order (here: the seed list);
- for a candidate mean m, two gamblers bet on x_i > m and on x_i < m:
  K⁺_t(m) = Π_i (1 + λ⁺_i(m)(x_i − m)), K⁻_t(m) = Π_i (1 − λ⁻_i(m)(x_i − m)),
  λ⁺_i(m) = min(λ_i, c/m), λ⁻_i(m) = min(λ_i, c/(1 − m)), c = ½ (``TRUNCATION``);
- the bet λ_i = √(2 log(2/α) / (σ̂²_{i−1} · i · log(1 + i))) uses only x_1 … x_{i−1}:
  μ̂_i = (½ + Σ_{j≤i} x_j)/(i + 1), σ̂²_i = (¼ + Σ_{j≤i} (x_j − μ̂_j)²)/(i + 1), σ̂²_0 = ¼;
- the hedged capital K_t(m) = max(θ K⁺_t(m), (1 − θ) K⁻_t(m)), θ = ½, is at most the martingale
  θK⁺ + (1 − θ)K⁻ (initial value 1) when m = μ, so by Ville's inequality
  P(∃t: K_t(μ) ≥ 1/α) ≤ α, and C_t = {m : K_s(m) < 1/α for all s ≤ t} is a (1 − α)-CS.

K⁺ is non-increasing and K⁻ non-decreasing in m, so C_t is an interval; it is found on a grid of
candidate means and widened outward by one grid step, so the reported interval contains C_t.
A quantity with known bounds [a, b] is mapped to [0, 1] by (x − a)/(b − a) and back.

P(X > Y) of two arms: seeds are paired across the arms in the seed list's order (fixed before any
result); the pair's statistic d = 1[x > y] + ½·1[x = y] lies in [0, 1] and has mean P(X > Y) +
½ P(X = Y), the quantity the fixed-n report estimates, when a seed's two outcomes are independent
draws of the arms (different baselines train independently on a shared seed; where the shared
seed couples them the estimand is that of the paired seeds). Its CS is the CS of the mean of d.
"""

from __future__ import annotations

import math

import numpy as np

ALPHA = 0.05  # default error rate of one CS: it misses the mean at some look with probability ≤ α
TRUNCATION = 0.5  # c of the bets' truncation λ ≤ c/m, c/(1 − m) (Waudby-Smith & Ramdas: ½ or ¾)
THETA = 0.5  # the hedge between the two gamblers
GRID = 2001  # candidate means on [0, 1] (step 0.0005)
EQUIVALENCE_BAND = (0.45, 0.55)  # default band of P(X > Y) read as "practically equivalent"
COMPARISON_VERDICTS = ("better", "worse", "equivalent", "undecided")
CLAIM_VERDICTS = ("agrees", "disagrees", "inconclusive")


def plugin_bets(x: np.ndarray, alpha: float = ALPHA) -> np.ndarray:
    """The predictable plug-in bets λ_1 … λ_n of ``x`` (last axis), each from the earlier values only."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[-1]
    t = np.arange(1, n + 1, dtype=np.float64)
    mu = (0.5 + np.cumsum(x, axis=-1)) / (t + 1.0)
    var = (0.25 + np.cumsum((x - mu) ** 2, axis=-1)) / (t + 1.0)
    previous = np.concatenate([np.full((*x.shape[:-1], 1), 0.25), var[..., :-1]], axis=-1)
    return np.sqrt(2.0 * math.log(2.0 / alpha) / (previous * t * np.log1p(t)))


def _hull(rejected: np.ndarray, capital: np.ndarray, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The interval of the grid points not rejected, widened by one grid step on each side; where
    every point is rejected (an interval narrower than the grid) the step around the least capital."""
    g = len(grid)
    kept = ~rejected
    anything = kept.any(axis=-1)
    first = np.where(anything, np.argmax(kept, axis=-1), np.argmin(capital, axis=-1))
    last = np.where(anything, g - 1 - np.argmax(kept[..., ::-1], axis=-1), first)
    return grid[np.maximum(first - 1, 0)], grid[np.minimum(last + 1, g - 1)]


def confidence_sequence(x: np.ndarray, alpha: float = ALPHA, grid: int = GRID) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the (1 − α) betting CS of the mean of ``x`` ∈ [0, 1] after each of its values
    (last axis; leading axes are independent sequences, e.g. simulated studies): arrays of the
    shape of ``x``, the running intersection (each interval inside the previous one)."""
    x = np.asarray(x, dtype=np.float64)
    if x.size and (np.nanmin(x) < 0.0 or np.nanmax(x) > 1.0 or not np.all(np.isfinite(x))):
        raise ValueError("confidence_sequence takes finite values in [0, 1]; map bounded values with to_unit")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    m = np.linspace(0.0, 1.0, grid)
    with np.errstate(divide="ignore"):
        cap_plus, cap_minus = TRUNCATION / m, TRUNCATION / (1.0 - m)  # inf at the ends: no truncation there
    bets = plugin_bets(x, alpha)
    lead = x.shape[:-1]
    log_plus = np.zeros((*lead, grid))
    log_minus = np.zeros((*lead, grid))
    rejected = np.zeros((*lead, grid), dtype=bool)
    low, high = np.empty(x.shape), np.empty(x.shape)
    threshold = math.log(1.0 / alpha)
    for t in range(x.shape[-1]):
        step = x[..., t, None] - m
        bet = bets[..., t, None]
        log_plus += np.log1p(np.minimum(bet, cap_plus) * step)
        log_minus += np.log1p(-np.minimum(bet, cap_minus) * step)
        capital = np.maximum(math.log(THETA) + log_plus, math.log(1.0 - THETA) + log_minus)
        rejected |= capital >= threshold
        low[..., t], high[..., t] = _hull(rejected, capital, m)
    return low, high


def to_unit(values: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    """``values`` ∈ [a, b] mapped to [0, 1]; a value outside the bounds is a ValueError naming it."""
    a, b = bounds
    v = np.asarray(values, dtype=np.float64)
    if not b > a:
        raise ValueError(f"bounds must be (low, high) with low < high, got {bounds}")
    outside = v[(v < a) | (v > b)]
    if len(outside):
        raise ValueError(f"value {outside[0]:g} lies outside the bounds [{a:g}, {b:g}]")
    return (v - a) / (b - a)


def mean_sequence(values: np.ndarray, bounds: tuple[float, float], alpha: float = ALPHA,
                  grid: int = GRID) -> tuple[np.ndarray, np.ndarray]:
    """The CS of the mean of ``values`` ∈ ``bounds`` (seed order), on their own scale."""
    a, b = bounds
    low, high = confidence_sequence(to_unit(values, bounds), alpha, grid)
    return a + (b - a) * low, a + (b - a) * high


def paired_statistic(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """d = 1[x > y] + ½·1[x = y] of seed-paired values (same shapes)."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    return (x > y) + 0.5 * (x == y)


def comparison_verdicts(low: np.ndarray, high: np.ndarray,
                        band: tuple[float, float] = EQUIVALENCE_BAND) -> np.ndarray:
    """better (the CS of P(X > Y) above 0.5), worse (below), equivalent (inside ``band``), else
    undecided; elementwise."""
    low, high = np.asarray(low), np.asarray(high)
    return np.select([low > 0.5, high < 0.5, (low >= band[0]) & (high <= band[1])],
                     ["better", "worse", "equivalent"], "undecided")


def naive_wald(x: np.ndarray, z: float = 1.959963984540054) -> tuple[np.ndarray, np.ndarray]:
    """The fixed-n 95 % Wald interval of the mean recomputed after each value (last axis): what a
    rule that looks repeatedly at an ordinary CI would use. Not anytime-valid (tests show it)."""
    x = np.asarray(x, dtype=np.float64)
    t = np.arange(1, x.shape[-1] + 1, dtype=np.float64)
    mean = np.cumsum(x, axis=-1) / t
    var = np.maximum(np.cumsum(x * x, axis=-1) / t - mean**2, 0.0) * t / np.maximum(t - 1.0, 1.0)
    half = z * np.sqrt(var / t)
    return mean - half, mean + half


def first_decided(verdicts: np.ndarray, undecided: str = "undecided") -> np.ndarray:
    """Index of the first look (last axis) with a verdict other than ``undecided``; −1 if none."""
    decided = np.asarray(verdicts) != undecided
    return np.where(decided.any(axis=-1), np.argmax(decided, axis=-1), -1)


def value_verdict(low: float, high: float, target: tuple[float, float], max_half_width: float) -> tuple[str, str]:
    """A value claim against the paper's [v − t, v + t]: disagrees when the CS misses it, agrees
    when it meets it with a half-width ≤ ``max_half_width``, else inconclusive; with the reason."""
    where = f"the CS [{low:.4g}, {high:.4g}]"
    if high < target[0] or low > target[1]:
        return "disagrees", f"{where} misses the paper's [{target[0]:.4g}, {target[1]:.4g}]"
    half = (high - low) / 2.0
    if half <= max_half_width:
        return "agrees", f"{where} meets the paper's [{target[0]:.4g}, {target[1]:.4g}] with half-width {half:.3g}"
    return "inconclusive", f"{where} meets the paper's value but its half-width {half:.3g} > {max_half_width:.3g}"


def bound_verdict(low: float, high: float, bound: float, below: bool) -> tuple[str, str]:
    """A below / above claim: agrees when the CS lies on the claimed side of ``bound``, disagrees
    when it lies on the other, else inconclusive; with the reason."""
    where = f"the CS [{low:.4g}, {high:.4g}]"
    side, other = ("below", "above") if below else ("above", "below")
    if (high < bound) if below else (low > bound):
        return "agrees", f"{where} lies {side} {bound:.4g}"
    if (low >= bound) if below else (high <= bound):
        return "disagrees", f"{where} lies {other} {bound:.4g}"
    return "inconclusive", f"{where} contains {bound:.4g}"


def relation_verdict(intervals: dict[str, tuple[float, float]], band: tuple[float, float]) -> tuple[str, str]:
    """A greater / best claim from the CS of P(X > Y) against each other arm: agrees when every one
    lies above 0.5; disagrees when one lies below 0.5 or inside the equivalence band (no practical
    difference); else inconclusive; with the reason."""
    verdicts = {o: str(comparison_verdicts(lo, hi, band)) for o, (lo, hi) in intervals.items()}
    shown = "; ".join(f"vs {o}: [{lo:.3f}, {hi:.3f}]" for o, (lo, hi) in intervals.items())
    worse = [o for o, v in verdicts.items() if v == "worse"]
    same = [o for o, v in verdicts.items() if v == "equivalent"]
    if worse:
        return "disagrees", f"P(X > {', '.join(worse)}) lies below 0.5 ({shown})"
    if same:
        return "disagrees", (f"practically equivalent to {', '.join(same)}: P(X > Y) inside "
                             f"[{band[0]:g}, {band[1]:g}] ({shown})")
    if all(v == "better" for v in verdicts.values()):
        return "agrees", f"every P(X > Y) lies above 0.5 ({shown})"
    return "inconclusive", f"a P(X > Y) contains 0.5 and is not inside [{band[0]:g}, {band[1]:g}] ({shown})"
