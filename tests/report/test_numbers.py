"""The report's number formatting: rates at 2 decimals, other metrics at 3 significant digits."""

from __future__ import annotations

import math

import pytest

from pgbaselines.report.numbers import fmt, fmt_interval, significant


@pytest.mark.parametrize(("x", "metric", "text"), [
    (0.1333, "success_rate", "0.13"),
    (0.5, "poi", "0.50"),
    (-0.004, "success_rate", "0.00"),       # rounds to zero: no sign
    (-0.01, "trap_rate", "-0.01"),
    (-400.0, "final_return", "-400"),
    (1234.56, "final_return", "1235"),
    (100.0, "final_return", "100"),
    (99.94, "final_return", "99.9"),
    (99.96, "final_return", "100"),          # 3 digits of the rounded value, not "100.0"
    (0.09996, "final_return", "0.100"),
    (35.24, "final_return", "35.2"),
    (3.14159, "advantage_std", "3.14"),
    (0.1333, "final_return", "0.133"),       # a PointMaze return: not "0"
    (-0.0123, "advantage_mean", "-0.0123"),
    (1.2e-9, "advantage_std", "0.000000"),   # at most 6 decimals
    (0.0, "final_return", "0"),
    (math.nan, "final_return", "–"),
    (None, "success_rate", "–"),
    (math.inf, "final_return", "inf"),
])
def test_one_value(x, metric, text):
    assert fmt(x, metric) == text


@pytest.mark.parametrize(("triple", "metric", "text"), [
    ((0.13, 0.033, 0.267), "final_return", "0.130 [0.033, 0.267]"),   # decimals of the largest
    ((-150.0, -210.4, -95.2), "final_return", "-150 [-210, -95]"),
    ((50.0, 2.0, 120.0), "final_return", "50 [2, 120]"),
    ((0.0, 0.0, 0.0), "final_return", "0 [0, 0]"),
    ((-0.0001, -0.2, 0.1), "final_return", "0.000 [-0.200, 0.100]"),
    ((0.13, 0.03, 0.27), "success_rate", "0.13 [0.03, 0.27]"),
    ((0.5, math.nan, 0.9), "final_return", "0.500 [nan, 0.900]"),
])
def test_an_interval_shares_its_decimals(triple, metric, text):
    assert fmt_interval(*triple, metric) == text


@pytest.mark.parametrize(("x", "text"), [
    (0.9996, "1.00"),         # not .3g's bare "1": 3 digits of the rounded value
    (0.85, "0.850"),           # trailing zero kept
    (0.000154, "0.000154"),    # the fixed-point range starts at 1e-4
    (7.86e-08, "7.86e-08"),    # a critic's TD loss: scientific below it
    (-3.14e-06, "-3.14e-06"),
    (35.24, "35.2"),
    (1234.5, "1234"),          # no decimals from 100 up (round half to even)
    (2.5e7, "2.50e+07"),       # scientific from 1e6 up
    (0.0, "0"),
    (-0.0, "0"),
    (math.nan, "–"),
    (math.inf, "–"),
    (None, "–"),
])
def test_significant_digits_of_any_scale(x, text):
    assert significant(x) == text

