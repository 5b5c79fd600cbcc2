"""How the report prints a number: by the metric's kind and its own scale.

Rates and probabilities get 2 decimals. Every other metric (a return, an advantage, a baseline's
diagnostic) has its own scale, a CarNav return in hundreds and a PointMaze return or advantage in
[0, 1], so it gets 3 significant digits, none after the point from 100 up: a fixed "no decimals"
would print a PointMaze return of 0.13 as 0. Pure Python, so the console summary can use it when
the rest of the report package cannot be imported.
"""

from __future__ import annotations

import math

MAX_DECIMALS = 6
FIXED_RANGE = (1e-4, 1e6)  # |x| printed in fixed point inside, in scientific notation outside


def decimals(metric: str, scale: float) -> int:
    """Digits after the point for ``metric`` at magnitude ``scale``."""
    if metric.endswith("_rate") or metric.startswith("poi"):
        return 2
    if not math.isfinite(scale):
        return 0
    scale = float(f"{scale:.3g}")  # the magnitude after rounding: 0.9996 is "1.00", 99.96 is "100"
    if scale == 0 or scale >= 100:
        return 0
    return min(MAX_DECIMALS, max(0, 2 - math.floor(math.log10(scale))))


def _fixed(x: float, places: int) -> str:
    text = f"{x:.{places}f}"
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text  # "-0" → "0"


def fmt(x: float | None, metric: str) -> str:
    """One value; "–" for a missing one."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return _fixed(x, decimals(metric, abs(x)))


def fmt_interval(value: float, low: float, high: float, metric: str) -> str:
    """``value [low, high]`` with one number of decimals for all three, set by the largest, so
    that the ends line up with the value."""
    scale = max((abs(v) for v in (value, low, high) if math.isfinite(v)), default=math.nan)
    places = decimals(metric, scale)
    return f"{_fixed(value, places)} [{_fixed(low, places)}, {_fixed(high, places)}]"


def significant(x: float | None) -> str:
    """A number of any scale (a critic's TD loss of 1e-7, an acceptance contrast, a p-value) at
    3 significant digits with its trailing zeros kept: 0.9996 prints as "1.00", not as ``.3g``'s
    bare "1" beside a column of "0.998"; scientific notation outside ``FIXED_RANGE``."""
    if x is None or not math.isfinite(x):
        return "–"
    if x == 0:
        return "0"
    if FIXED_RANGE[0] <= abs(x) < FIXED_RANGE[1]:
        return _fixed(x, decimals("", abs(x)))
    return f"{x:.2e}"
