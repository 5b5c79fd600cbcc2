"""Did each control variate reduce the advantage's variance? Var(A)/Var(Â) over the first and the
last third of training (``variance.csv`` and the report's "Control variates" tables).

A baseline that declares the diagnostic ``var_ratio`` (Var of the advantage it returns over Var
of the critic's GAE advantage Â, per iteration) gets one row per env. Per seed and third, the
window's ratio is pooled, Σ_i Var(A_i) / Σ_i Var(Â_i) over its iterations i (Var(A_i) from
``advantage/std``, Var(Â_i) = Var(A_i) / ratio_i): the variance the window's updates carried in
all against what plain GAE would have carried. A mean of per-iteration ratios would instead be
set by the iterations where Var(Â) is tiny (late in a sparse task, Â's std falls below 1 %
of its early value). The cell's figure is the mean over seeds, with the seeds above 1 counted.

Status (a fixed rule, not tuned to any result): *inflating variance* when the last third's mean
exceeds 1 (the report marks the baseline so beside its results); *no reduction early* when the
first third's mean is ≥ 1; *no measurable reduction* when the last third's mean lies within
``NEGLIGIBLE`` (1 %) below 1 (a ratio printed as 1.000 is no reduction: Q-Prop's critic on a task
whose rollouts never find the reward learns Q ≡ 0, its control variate 0); else *reduces variance*.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import pandas as pd

from pgbaselines.report.load import RunData, series

RATIO_KEY = "var_ratio"
THIRDS = ("first", "last")
INFLATING = "inflating variance"
NEGLIGIBLE = 0.01  # a last-third ratio in (1 − NEGLIGIBLE, 1] reduces nothing worth the name
COLUMNS = ["env", "baseline", "n_trials", "first_iterations", "first_ratio", "first_seeds_above_1",
           "last_iterations", "last_ratio", "last_seeds_above_1", "status"]


def pooled_ratio(ratio: pd.Series, advantage_std: pd.Series) -> float:
    """Σ Var(A_i) / Σ Var(Â_i) over the iterations where both are finite and positive (NaN if none)."""
    r = ratio.to_numpy(dtype=float)
    var_a = advantage_std.to_numpy(dtype=float) ** 2
    ok = np.isfinite(r) & np.isfinite(var_a) & (r > 0) & (var_a > 0)
    if not ok.any():
        return math.nan
    return float(var_a[ok].sum() / (var_a[ok] / r[ok]).sum())


def third(frame: pd.DataFrame, which: str) -> pd.DataFrame:
    """The first or last third of the iterations (at least one)."""
    n = max(1, math.ceil(len(frame) / 3))
    return frame.iloc[:n] if which == "first" else frame.iloc[-n:]


def status_of(first: float, last: float) -> str:
    if last > 1:
        return INFLATING
    if first >= 1:
        return "no reduction early"
    if math.isnan(first) or math.isnan(last):
        return "not logged"
    if last > 1 - NEGLIGIBLE:
        return "no measurable reduction"
    return "reduces variance"


def variance_frame(run: RunData, own: Mapping[str, Mapping[str, str]]) -> pd.DataFrame:
    """One row per env × baseline that declares ``var_ratio`` and has complete trials."""
    rows = []
    for env in run.envs:
        for baseline in run.baselines:
            if RATIO_KEY not in own.get(baseline, {}):
                continue
            trials = run.complete_trials(env, baseline)
            ratios = series(trials, f"baseline/{RATIO_KEY}")
            stds = series(trials, "advantage/std")
            if ratios.empty or stds.empty:
                continue
            row: dict[str, object] = {"env": env, "baseline": baseline, "n_trials": len(trials)}
            for which in THIRDS:
                part = third(ratios, which)
                per_seed = np.array([pooled_ratio(part[s], stds.loc[part.index, s]) for s in part.columns
                                     if s in stds])
                finite = per_seed[np.isfinite(per_seed)]
                row[f"{which}_iterations"] = f"{int(part.index[0])}–{int(part.index[-1])}"
                row[f"{which}_ratio"] = float(finite.mean()) if finite.size else math.nan
                row[f"{which}_seeds_above_1"] = int((finite > 1).sum())
            row["status"] = status_of(float(row["first_ratio"]), float(row["last_ratio"]))
            rows.append(row)
    return pd.DataFrame(rows, columns=COLUMNS)


def inflating(frame: pd.DataFrame, env: str) -> set[str]:
    """The baselines of ``env`` whose control variate inflates the variance."""
    if frame is None or frame.empty:
        return set()
    rows = frame[(frame["env"] == env) & (frame["status"] == INFLATING)]
    return set(rows["baseline"])
