"""Per-cell curves: every series of a cell summarised over its seeds, per iteration.

A report keeps these instead of every trial's series, so its size does not grow with the seeds:
one row per (env, baseline, iteration, series) with the number of seeds that have a value, their
mean, standard deviation and 5/25/50/75/95 % quantiles (linear interpolation, numpy's default),
at ``FLOAT_FORMAT`` precision. The per-trial series themselves, every digit, stay in the run
folder (``<env>/<baseline>/seed-<k>/progress.csv`` and ``eval.csv``).
"""

from __future__ import annotations

import pandas as pd

from pgbaselines.report.load import CURVES_COLUMNS

CELL_CURVES_FILE = "cell_curves.csv.gz"
FLOAT_FORMAT = "%.4g"  # 4 significant digits: far below the seed-to-seed spread of any series
QUANTILES = {"p5": 0.05, "p25": 0.25, "p50": 0.5, "p75": 0.75, "p95": 0.95}
KEYS = ["env", "baseline", "iteration"]
COLUMNS = [*KEYS, "timesteps", "series", "n", "mean", "std", *QUANTILES]


def cell_curves(wide: pd.DataFrame) -> pd.DataFrame:
    """Per-trial series, wide (``load.curves_frame``: one row per trial × iteration) → the cell
    summary, long, in the order of ``wide`` (grid order) and then of the series names."""
    series = [c for c in wide.columns if c not in CURVES_COLUMNS]
    if wide.empty or not series:
        return pd.DataFrame(columns=COLUMNS)
    long = wide.melt(id_vars=[*KEYS, "timesteps"], value_vars=series, var_name="series").dropna(subset=["value"])
    groups = long.groupby([*KEYS, "series"], sort=False)
    values = groups["value"]
    quantiles = values.quantile(list(QUANTILES.values())).unstack()
    quantiles.columns = list(QUANTILES)
    moments = pd.DataFrame({"timesteps": groups["timesteps"].max(), "n": values.count(), "mean": values.mean(),
                            "std": values.std(ddof=1)})
    out = pd.concat([moments, quantiles], axis=1).reset_index()
    out["timesteps"] = out["timesteps"].astype("Int64")
    cells = {key: i for i, key in enumerate(dict.fromkeys(zip(wide["env"], wide["baseline"], strict=True)))}
    out["_cell"] = [cells[key] for key in zip(out["env"], out["baseline"], strict=True)]
    out = out.sort_values(["_cell", "iteration", "series"], kind="mergesort")
    return out[COLUMNS].reset_index(drop=True)


def cell_series(cells: pd.DataFrame, env: str, baseline: str, series: str) -> pd.DataFrame:
    """One cell's summary of one series, indexed by iteration."""
    rows = cells[(cells["env"] == env) & (cells["baseline"] == baseline) & (cells["series"] == series)]
    return rows.set_index("iteration").sort_index()
