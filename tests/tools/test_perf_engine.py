"""``perf engine --repeats``: a row's figures are the median and range of its rounds, and its
verdicts are the median's (hand-made rounds, no training)."""

from __future__ import annotations

from pgbaselines.tools.perf_engine import _row

SHARES = dict.fromkeys(("rollout", "env_step", "gae", "baseline", "update", "metrics", "evaluation"), 0.1)


def _rounds(sb3: list[float], vec: list[float], peak: float = 900.0) -> tuple[list[dict], list[dict]]:
    return ([{"seconds": s, "peak_mb": 300.0} for s in sb3],
            [{"seconds": v, "peak_mb": peak, "shares": SHARES} for v in vec])


def test_the_verdict_uses_the_median_round() -> None:
    # K = 10, ratios of the three rounds 10 × 1.0 / 0.5 = 20, 10 × 1.0 / 1.0 = 10, 10 × 1.0 / 0.9 ≈ 11.1
    row = _row("vpi", 10, *_rounds([1.0, 1.0, 1.0], [0.5, 1.0, 0.9]))
    assert row["throughput ratio"] == "11.1 (10.0–20.0)"
    assert row["target"] == "≥ 12×" and row["met"] == "no"  # the best round alone would have met it
    assert row["vectorized s/iter"] == "0.900 (0.500–1.000)"


def test_one_round_shows_its_value_and_k64_its_memory_target() -> None:
    row = _row("oc", 64, *_rounds([1.0], [2.0], peak=3500.0))
    assert row["throughput ratio"] == "32.0" and row["met"] == "yes"
    assert row["peak MB (vectorized / sb3)"] == "3500 / 300 (> 3072)"
    assert _row("stein", 1, *_rounds([1.0], [0.5]))["met"] == "-"


def test_the_rows_trials_are_the_paper_grids():
    """Every row trains the `paper` experiment's car task at its settings: the env the benchmark
    names must be one of that grid's (a task version the grid left fails here, not at run time)."""
    from pgbaselines.run.config import load_experiment
    from pgbaselines.tools.perf_engine import ENV_ID, _trials

    assert ENV_ID in load_experiment("paper").envs
    trials = _trials("vpi", 2, "vectorized")
    assert len(trials) == 2 and {t.env_id for t in trials} == {ENV_ID}
