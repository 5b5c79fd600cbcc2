"""The control variates' variance table: the pooled ratio and the status rule by hand, and the
table of a real run folder of a baseline that logs ``var_ratio``."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rich.console import Console

from pgbaselines.report.build import write_report
from pgbaselines.report.variance import COLUMNS, INFLATING, pooled_ratio, status_of, third
from pgbaselines.run.config import experiment_from_document
from pgbaselines.run.runner import run_experiment

ENV = "pgbaselines/CarNav-v1"


def test_pooled_ratio_by_hand():
    """Var(A) = 4, 1 with ratios 2, 0.5 → Var(Â) = 2, 2 → (4 + 1) / (2 + 2) = 1.25, where the
    mean of the ratios would say 1.25 too by chance; a third iteration with a tiny Var(Â) moves
    the mean of ratios to 34 but the pooled ratio only to (5 + 1) / (4 + 0.01) ≈ 1.496."""
    assert pooled_ratio(pd.Series([2.0, 0.5]), pd.Series([2.0, 1.0])) == pytest.approx(1.25)
    pooled = pooled_ratio(pd.Series([2.0, 0.5, 100.0]), pd.Series([2.0, 1.0, 1.0]))
    assert pooled == pytest.approx(6.0 / 4.01)
    assert math.isnan(pooled_ratio(pd.Series([np.nan, 0.0]), pd.Series([1.0, 1.0])))


def test_thirds_and_status_rule():
    frame = pd.DataFrame({"x": range(10)}, index=range(1, 11))
    assert list(third(frame, "first").index) == [1, 2, 3, 4] and list(third(frame, "last").index) == [7, 8, 9, 10]
    assert status_of(0.4, 1.2) == INFLATING
    assert status_of(1.0, 0.9) == "no reduction early"
    assert status_of(0.4, 0.9) == "reduces variance"
    assert status_of(0.4, 0.989) == "reduces variance"
    assert status_of(0.9999, 0.9999) == status_of(0.4, 0.995) == "no measurable reduction"
    assert status_of(math.nan, math.nan) == "not logged"


@pytest.fixture(scope="module")
def stein_report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    doc = {
        "name": "tiny-cv", "description": "variance table test", "envs": [ENV], "baselines": ["vpi", "stein"],
        "seeds": [0, 1], "iterations": 3, "engine": "vectorized",
        "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
        "eval": {"every_iterations": 3, "episodes": 2},
    }
    folder = tmp_path_factory.mktemp("run") / "tiny-cv"
    summary = run_experiment(experiment_from_document(doc), folder, workers=1, command=["pgbaselines", "run", "t"],
                             console=Console(file=io.StringIO()))
    assert not summary.failed
    return write_report(folder, reps=200)


def test_variance_table_of_a_real_run(stein_report: Path):
    """Only the baseline that declares ``var_ratio`` gets a row; its figures are the pooled
    ratios of its progress.csv, averaged over the seeds."""
    frame = pd.read_csv(stein_report.parent / "variance.csv")
    assert list(frame.columns) == COLUMNS
    assert frame["baseline"].tolist() == ["stein"]
    row = frame.iloc[0]
    assert row["first_iterations"] == "1–1" and row["last_iterations"] == "3–3"
    run = stein_report.parent.parent
    per_seed = []
    for seed in (0, 1):
        progress = pd.read_csv(run / "CarNav-v1" / "stein" / f"seed-{seed}" / "progress.csv")
        per_seed.append(pooled_ratio(progress["baseline/var_ratio"].iloc[-1:], progress["advantage/std"].iloc[-1:]))
    assert row["last_ratio"] == pytest.approx(np.mean(per_seed), rel=1e-9)
    assert row["status"] == status_of(row["first_ratio"], row["last_ratio"])
    text = stein_report.read_text()
    assert "### Control variates: Var(A)/Var(Â)" in text
    flagged = f"**stein** (*{INFLATING}*)" in text
    assert flagged == (row["status"] == INFLATING)
