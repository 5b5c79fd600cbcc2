"""What each baseline did to the advantage, early and late in training (diagnostics.csv and the
report's "Baseline diagnostics" tables).

For every env × baseline cell and two windows — the first and the last tenth of the iterations —
the per-iteration values of a few progress.csv metrics are averaged over the window, then over
the seeds. They explain a result rather than rank baselines: an OC advantage whose std equals
the std of V_oc over the visited states is A ≈ −V_oc(s) (the returns are ≈ 0), so its spread
says where the policy was, not which action was better. The baseline's explained variance is
left out: with returns ≈ 0 its denominator vanishes and window means reach −10⁶ (curves.csv.gz
has it per iteration).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pgbaselines.report.load import RunData, series

WINDOW_FRACTION = 0.1  # each window is this share of the iterations (at least one)
WINDOWS = ("first", "last")
# (progress.csv metric, column of diagnostics.csv, table header)
DIAGNOSTIC_METRICS = (
    ("advantage/mean", "advantage_mean", "A mean"),
    ("advantage/std", "advantage_std", "A std"),
    ("advantage/frac_positive", "advantage_frac_positive", "A > 0"),
    ("baseline/v_oc_mean", "v_oc_mean", "V_oc mean"),
    ("baseline/v_oc_std", "v_oc_std", "V_oc std"),
    ("rollout/episode_return", "rollout_return", "rollout return"),
)
DIAGNOSTICS_COLUMNS = ["env", "baseline", "window", "iterations", "n_trials",
                       *[column for _, column, _ in DIAGNOSTIC_METRICS]]


def _window(frame: pd.DataFrame, window: str) -> pd.DataFrame:
    n = max(1, math.ceil(len(frame) * WINDOW_FRACTION))
    return frame.iloc[:n] if window == "first" else frame.iloc[-n:]


def _window_mean(part: pd.DataFrame) -> float:
    """Mean over the window's iterations per seed, then over the seeds (NaN if nothing logged)."""
    per_seed = part.mean(axis=0, skipna=True).to_numpy(dtype=float)
    return float(np.nanmean(per_seed)) if np.isfinite(per_seed).any() else math.nan


def diagnostics_frame(run: RunData) -> pd.DataFrame:
    """One row per env × baseline × window with complete trials; a metric a baseline does not log
    (V_oc for anything but an OC baseline) is NaN."""
    rows = []
    for env in run.envs:
        for baseline in run.baselines:
            trials = run.complete_trials(env, baseline)
            if not trials:
                continue
            cell = {w: {"env": env, "baseline": baseline, "window": w, "n_trials": len(trials)} for w in WINDOWS}
            for metric, column, _ in DIAGNOSTIC_METRICS:
                values = series(trials, metric)
                for window, row in cell.items():
                    if values.empty:
                        row[column] = math.nan
                        continue
                    part = _window(values, window)
                    row["iterations"] = f"{int(part.index[0])}–{int(part.index[-1])}"
                    row[column] = _window_mean(part)
            rows += cell.values()
    return pd.DataFrame(rows, columns=DIAGNOSTICS_COLUMNS)
