"""``pgbaselines perf evaluation`` measures both routes on the same evaluations and finds the same
returns (tiny sizes; the figures themselves are the benchmark's, not a test's)."""

from __future__ import annotations

from pgbaselines.tools.perf_evaluation import evaluation_perf_rows


def test_both_routes_play_the_same_evaluations():
    rows = evaluation_perf_rows(["pgbaselines/CarNav-v1"], episodes=3, evaluations=2)
    assert [r["route"] for r in rows] == ["rebuilt", "reused"]
    assert all(r["same_returns"] is True and r["copies"] == 3 and r["later_s"] >= 0 for r in rows)
    assert rows[0]["speedup"] == 1.0
