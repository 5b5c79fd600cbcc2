"""What each baseline did to the advantage, early and late in training (diagnostics.csv and the
report's "Baseline diagnostics" tables).

For every env × baseline cell and two windows — the first and the last tenth of the iterations —
the per-iteration values of progress.csv metrics are averaged over the window, then over the
seeds: the ones every baseline logs (the raw advantage and the rollout return) and the ones a
baseline declares as its own (``Baseline.diagnostics``: Stein's φ loss, Q-Prop's η, OC's V_oc,
a plug-in's own keys). They explain a result rather than rank baselines: an OC advantage whose
std equals the std of V_oc over the visited states is A ≈ −V_oc(s) (the returns are ≈ 0), so
its spread says where the policy was, not which action was better. The baseline's explained
variance is left out: with returns ≈ 0 its denominator vanishes and window means reach −10⁶
(curves.csv.gz has it per iteration).

Beside them, per outcome (goal, trap, collision, timeout), the value the baseline's advantage
compares returns with (V^π, or V_oc for OC) against the Monte-Carlo return-to-go over the last
20 steps of the episodes that ended so (``value_gap/…``, ``harness/metrics.py``): a large V − G
before collisions says the baseline rates doomed states as good ones, and GAE then barely charges
the actions that led there (``value_gap_lines``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import pandas as pd

from pgbaselines.envs.outcomes import EPISODE_OUTCOMES
from pgbaselines.harness.metrics import VALUE_GAP_STEPS
from pgbaselines.report.load import RunData, series
from pgbaselines.report.numbers import significant
from pgbaselines.run.trial_config import ALIAS_KEY

WINDOW_FRACTION = 0.1  # each window is this share of the iterations (at least one)
WINDOWS = ("first", "last")
# (progress.csv metric, column of diagnostics.csv, table header), logged for every baseline
DIAGNOSTIC_METRICS = (
    ("advantage/mean", "advantage_mean", "A mean"),
    ("advantage/std", "advantage_std", "A std"),
    ("advantage/frac_positive", "advantage_frac_positive", "A > 0"),
    ("rollout/episode_return", "rollout_return", "rollout return"),
)
BASE_COLUMNS = ["env", "baseline", "window", "iterations", "n_trials"]
# the value against the Monte-Carlo return before each outcome (harness/metrics.py's value_gap/…):
# per label the gap V − G, its two means and the episodes per iteration
GAP_PARTS = (("", "V − G"), ("_value", "V"), ("_return", "G"), ("_episodes", "episodes"))
VALUE_GAP_METRICS = tuple((f"value_gap/{o.label}{suffix}", f"value_gap_{o.label}{suffix}")
                          for o in EPISODE_OUTCOMES for suffix, _ in GAP_PARTS)


def own_diagnostics(run: RunData) -> dict[str, Mapping[str, str]]:
    """Per grid baseline, the diagnostics its class declares (key → header); a baseline whose
    class is no longer installed declares none."""
    from pgbaselines.baselines import available_baselines

    classes = available_baselines()
    out: dict[str, Mapping[str, str]] = {}
    for name in run.baselines:
        config = next((c for (_, b, _), c in run.planned.items() if b == name), {})
        registered = str((config.get("baseline_config") or {}).get(ALIAS_KEY, name))
        cls = classes.get(registered)
        out[name] = dict(cls.diagnostics) if cls is not None else {}
    return out


def _window(frame: pd.DataFrame, window: str) -> pd.DataFrame:
    n = max(1, math.ceil(len(frame) * WINDOW_FRACTION))
    return frame.iloc[:n] if window == "first" else frame.iloc[-n:]


def _window_mean(part: pd.DataFrame) -> float:
    """Mean over the window's iterations per seed, then over the seeds (NaN if nothing logged)."""
    per_seed = part.mean(axis=0, skipna=True).to_numpy(dtype=float)
    return float(np.nanmean(per_seed)) if np.isfinite(per_seed).any() else math.nan


def diagnostics_frame(run: RunData, own: Mapping[str, Mapping[str, str]] | None = None) -> pd.DataFrame:
    """One row per env × baseline × window with complete trials: the common metrics, then one
    column per declared key of any baseline (``baseline/<key>`` in progress.csv; NaN for the
    baselines that do not declare it)."""
    own = own_diagnostics(run) if own is None else own
    own_keys = list(dict.fromkeys(k for keys in own.values() for k in keys))
    metrics = ([(m, c) for m, c, _ in DIAGNOSTIC_METRICS] + list(VALUE_GAP_METRICS)
               + [(f"baseline/{k}", k) for k in own_keys])
    rows = []
    for env in run.envs:
        for baseline in run.baselines:
            trials = run.complete_trials(env, baseline)
            if not trials:
                continue
            cell = {w: {"env": env, "baseline": baseline, "window": w, "n_trials": len(trials)} for w in WINDOWS}
            for metric, column in metrics:
                declared = column not in own_keys or column in own.get(baseline, {})
                values = series(trials, metric) if declared else pd.DataFrame()
                for window, row in cell.items():
                    if values.empty:
                        row[column] = math.nan
                        continue
                    part = _window(values, window)
                    row["iterations"] = f"{int(part.index[0])}–{int(part.index[-1])}"
                    row[column] = _window_mean(part)
            rows += cell.values()
    return pd.DataFrame(rows, columns=[*BASE_COLUMNS, *(c for _, c in metrics)])


def value_gap_lines(rows: pd.DataFrame) -> list[str]:
    """The report's value-against-return table of one env's ``diagnostics_frame`` rows: per
    baseline and window, V − G (V / G) for each outcome with episodes."""
    labels = [o.label for o in EPISODE_OUTCOMES
              if f"value_gap_{o.label}" in rows and rows[f"value_gap_{o.label}"].notna().any()]
    if not labels:
        return []

    def cell(r: pd.Series, label: str) -> str:
        gap = r[f"value_gap_{label}"]
        if not np.isfinite(gap):
            return "–"
        return (f"{significant(gap)} ({significant(r[f'value_gap_{label}_value'])} / "
                f"{significant(r[f'value_gap_{label}_return'])}; {r[f'value_gap_{label}_episodes']:.1f} ep.)")

    lines = ["#### Value against return before each outcome", "",
             f"Over the last {VALUE_GAP_STEPS} steps of the rollout episodes that ended so: the value the baseline's "
             "advantage compares returns with (V^π; V_oc for OC) minus the discounted Monte-Carlo return-to-go G "
             "within the episode, then V / G and the episodes per iteration; averaged over the window's iterations, "
             "then over the seeds (`value_gap_*` in `diagnostics.csv`). A V − G far above 0 before collisions: the "
             "baseline rates states that are about to crash as good ones.", "",
             "| baseline | iterations | " + " | ".join(f"{lab}: V − G (V / G)" for lab in labels) + " |",
             "|---|---|" + "---|" * len(labels)]
    for _, r in rows.iterrows():
        lines.append(f"| **{r['baseline']}** | {r['window']} ({r['iterations']}) | "
                     + " | ".join(cell(r, lab) for lab in labels) + " |")
    return [*lines, ""]
