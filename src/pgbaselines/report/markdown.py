"""report.md: the run's provenance, per-env tables with 95 % CIs, figures and the paper check.

Pure text rendering of what ``build`` computed: no statistics are computed here and no time
stamps are written, so the same run folder always renders to the same bytes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import pandas as pd

from pgbaselines.envs import task_spec_of
from pgbaselines.envs.outcomes import EPISODE_OUTCOMES
from pgbaselines.report.analysis import POI_METRICS, REFERENCE, Aggregate, CellSummary
from pgbaselines.report.claims import MIN_SEEDS, ClaimCheck
from pgbaselines.report.diagnostics import DIAGNOSTIC_METRICS, value_gap_lines
from pgbaselines.report.figures import FigureResult
from pgbaselines.report.load import FINAL_WINDOW, SUCCESS_THRESHOLD, RunData
from pgbaselines.report.numbers import fmt, fmt_interval, significant
from pgbaselines.report.power import BOOTSTRAP as POWER_BOOTSTRAP
from pgbaselines.report.power import LADDER, STUDIES, TARGET_POWER, needed_text
from pgbaselines.report.stats import Estimate
from pgbaselines.report.variance import INFLATING, inflating
from pgbaselines.run.claims import RATE_HALF_WIDTH
from pgbaselines.run.portable import portable_command

TABLE_METRICS = (
    ("success_rate", "success"), ("trap_rate", "trap"), ("collision_rate", "collision"),
    ("timeout_rate", "timeout"), ("final_return", "final return"),
    ("final_training_return", f"training return (last {FINAL_WINDOW} it.)"),
)


def fmt_est(e: Estimate | None, metric: str) -> str:
    if e is None or math.isnan(e.value):
        return "–"
    return fmt_interval(e.value, e.low, e.high, metric)


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows]
    return [*out, ""]


def _hours(seconds: float) -> str:
    if math.isnan(seconds):
        return "–"
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min" if seconds < 7200 else f"{seconds / 3600:.2f} h"


# ---- header -------------------------------------------------------------------------------------
def _invocation_seconds(invocation: dict[str, Any]) -> float | None:
    """Wall time of one `run` invocation: its own if it finished, up to its last finished trial
    if it was interrupted (see RunStore.record_progress), None if it left no timing."""
    for key in ("wall_seconds", "wall_seconds_so_far"):
        if key in invocation:
            return float(invocation[key])
    return None


def _invocation_timing(invocation: dict[str, Any]) -> str:
    seconds = _invocation_seconds(invocation)
    if seconds is None:
        return "interrupted, not timed"
    if "wall_seconds" in invocation:
        left = invocation.get("trials_left")
        stopped = f", stopped by --stop-after with {left} not started" if left else ""
        return f"ran {_hours(seconds)}, {invocation.get('trials_run', '?')} trial(s){stopped}"
    return f"interrupted after {_hours(seconds)}, {invocation.get('trials_done', '?')} trial(s) finished"


def wall_time(invocations: list[dict[str, Any]]) -> str:
    timed = [s for s in map(_invocation_seconds, invocations) if s is not None]
    untimed = len(invocations) - len(timed)
    partly_timed = sum("wall_seconds" not in i for i in invocations) - untimed
    text = f"{_hours(sum(timed))} over {len(invocations)} invocation(s)"
    notes = []
    if partly_timed:
        notes.append(f"{partly_timed} interrupted, counted up to its last finished trial")
    if untimed:
        notes.append(f"{untimed} interrupted and not timed, not counted")
    return text + (f" ({'; '.join(notes)})" if notes else "")


def machine_changes(invocations: list[dict[str, Any]]) -> str:
    """The machine facts that differ between invocations, each with its values in order, e.g.
    ``torch_cpu_capability AVX2 → AVX512``; empty when every invocation ran on alike machines."""
    machines = [i.get("machine") for i in invocations if isinstance(i.get("machine"), dict)]
    keys = sorted({k for m in machines for k in m})
    changes = []
    for key in keys:
        values = list(dict.fromkeys(str(m.get(key, "unrecorded")) for m in machines))
        if len(values) > 1:
            changes.append(f"{key} {' → '.join(values)}")
    return "; ".join(changes)


def header_lines(run: RunData, trial_seconds: float) -> list[str]:
    lines = [f"# Report: `{run.name}`", ""]
    if run.partial:
        done = sum(d for _, _, d, _ in run.cell_counts())
        planned = sum(p for _, _, _, p in run.cell_counts())
        lines += [f"> **PARTIAL** — {done} of {planned} planned trials are complete; "
                  "every number below is over the complete trials only.", ""]
    if run.description:
        lines += [run.description.strip(), ""]
    invocations: list[dict[str, Any]] = list(run.run_info.get("invocations", []))
    lines += ["## Run", ""]
    rows = [["run folder", f"`{run.run_dir.name}`"], ["seeds", ", ".join(map(str, run.seeds)) or "–"],
            ["engine", f"`{run.document.get('engine', 'sb3')}` (docs/engine.md)"]]
    for env in run.envs:
        budget = run.trial_budget(env)
        if budget:
            total = budget["iterations"] * budget["n_steps"] * budget["n_envs"]
            rows.append([f"budget `{env}`", f"{budget['iterations']} iterations × {budget['n_steps']} n_steps × "
                         f"{budget['n_envs']} n_envs = {total:,} env steps per trial"])
    revisions = list(dict.fromkeys(str(i.get("git_revision", "unknown")) for i in invocations))
    rows.append(["git revision", ", ".join(f"`{r}`" for r in revisions) or "–"])
    rows.append(["wall time", wall_time(invocations)])
    rows.append(["trial compute time", f"{_hours(trial_seconds)} summed over complete trials"])
    machine = invocations[-1].get("machine", {}) if invocations else {}
    if machine:
        rows.append(["machine", ", ".join(f"{k} {machine[k]}" for k in sorted(machine))])
    if drift := machine_changes(invocations):  # float results can drift apart across machines
        rows.append(["machine changed", f"{drift} between invocations: trials from different machines "
                     "need not agree bit for bit (README, Run folders)"])
    if run.run_info.get("log_problem"):  # the command lines, revisions and times above are what remains
        rows.append(["invocation log", f"{run.run_info['log_problem']}: commands, revisions and times are "
                     "shown as far as they could be read"])
    lines += markdown_table(["", ""], rows)
    if invocations:
        lines += ["Command line(s) (`RUN`: the run folder; other paths relative to the repository):", "", "```"]
        lines += [f"{portable_command(i.get('command', []), run.run_dir) or '(command line not recorded)'}"
                  f"    # started {i.get('started', '?')}, "
                  + _invocation_timing(i) for i in invocations]
        lines += ["```", ""]
        packages = invocations[-1].get("packages", {})
        changed = sorted({k for i in invocations for k, v in i.get("packages", {}).items() if packages.get(k) != v})
        if packages:
            lines += ["Package versions (last invocation):", ""]
            lines += markdown_table(["package", "version"], [[k, str(packages[k])] for k in sorted(packages)])
        if changed:
            lines += [f"Package versions changed between invocations: {', '.join(changed)}.", ""]
    return lines


def completeness_lines(run: RunData) -> list[str]:
    lines = ["## Completeness", ""]
    rows = []
    for env in run.envs:
        counts = {b: (d, p) for e, b, d, p in run.cell_counts() if e == env}
        rows.append([f"`{env}`"] + [f"{counts[b][0]}/{counts[b][1]}" for b in run.baselines])
    lines += markdown_table(["env", *list(run.baselines)], rows)
    incomplete = [t for t in run.trials if t.status == "incomplete"]
    stale = [t for t in run.trials if t.status == "stale"]
    damaged = [t for t in run.trials if t.status == "damaged"]
    if incomplete:
        lines += ["Folders without result.json (running or failed; excluded): "
                  + ", ".join(f"`{t.folder.relative_to(run.run_dir)}`" for t in incomplete) + ".", ""]
    if damaged:
        lines += ["Damaged folders (a result.json that fails the store's check; excluded, rerun on resume): "
                  + ", ".join(f"`{t.folder.relative_to(run.run_dir)}` ({t.problem})" for t in damaged) + ".", ""]
    if stale:
        lines += ["Folders holding another config than the experiment's (excluded): "
                  + ", ".join(f"`{t.folder.relative_to(run.run_dir)}`" for t in stale) + ".", ""]
    if run.grid_note:
        lines += [f"Note: {run.grid_note}.", ""]
    lines += excluded_lines(run)
    return lines


def excluded_lines(run: RunData) -> list[str]:
    """Which seeds never count, where, why, and which complete trials that sets aside."""
    if not run.excluded:
        return ["Every seed counts: the experiment declares no seed that chose anything "
                "(`[[excluded_seeds]]`, tuning seeds).", ""]
    lines = ["Seeds that never count (they chose something; their trials are in `trials.csv` with `counted` "
             "false and in no table, claim or figure below):", ""]
    rows = []
    for e in run.excluded:
        set_aside = [t for t in run.complete_trials(counted=False) if not t.counted and e.covers(t.env_id, t.seed)]
        rows.append([", ".join(map(str, e.seeds)), ", ".join(f"`{x}`" for x in e.envs) or "every env", e.reason,
                     str(len(set_aside))])
    return [*lines, *markdown_table(["seeds", "envs", "why", "complete trials set aside"], rows)]


# ---- per env ------------------------------------------------------------------------------------
OUTCOME_RATES = tuple(o.rate_column for o in EPISODE_OUTCOMES)  # success, trap, collision, timeout
UNFLAGGED_TOLERANCE = 0.005  # float rounding of four means of per-trial rates


def _unflagged_lines(cells: list[CellSummary]) -> list[str]:
    """A note where the four outcome rates of a cell do not add up to 1: its episodes ended (an
    env's own termination) with none of the outcome flags set, e.g. a plug-in env whose adapter
    does not write them (``envs/outcomes.py``), so no column above counts them."""
    shares = {c.baseline: 1.0 - sum(c.mean[m].value for m in OUTCOME_RATES if c.mean.get(m) is not None)
              for c in cells if c.n_trials and all(c.mean.get(m) is not None for m in OUTCOME_RATES)}
    shown = [f"**{b}** {share:.2f}" for b, share in shares.items() if share > UNFLAGGED_TOLERANCE]
    if not shown:
        return []
    return ["Outcome flags missing: a share of the evaluation episodes ended with no outcome flag "
            "(success, trap, collision, timeout) and is counted in none of those columns: "
            + ", ".join(shown) + ". The env terminates episodes the suite cannot classify; an adapted env's "
            "`info` should carry the flags of `envs/outcomes.py`.", ""]


def env_lines(env: str, cells: list[CellSummary], figures: list[FigureResult],
              diagnostics: pd.DataFrame | None = None, own: Mapping[str, Mapping[str, str]] | None = None,
              variance: pd.DataFrame | None = None) -> list[str]:
    cells = [c for c in cells if c.env == env]
    flagged = inflating(variance, env) if variance is not None else set()
    lines = [f"## `{env}`", "", "### Final policies (deterministic evaluation after the last iteration)", ""]
    header = ["baseline", "n"] + [label for _, label in TABLE_METRICS] + [f"reached {SUCCESS_THRESHOLD:.0%} success"]
    rows, iqm_rows = [], []
    for c in cells:
        reached = f"{c.n_reached}/{c.n_trials}" + (f" (median {c.median_steps:,.0f} steps)" if c.n_reached else "")
        label = f"**{c.baseline}**" + (f" (*{INFLATING}*)" if c.baseline in flagged else "")
        rows.append([label, f"{c.n_trials}/{c.n_planned}"]
                    + [fmt_est(c.mean.get(m), m) for m, _ in TABLE_METRICS] + [reached if c.n_trials else "–"])
        iqm_rows.append([f"**{c.baseline}**", f"{c.n_trials}"] + [fmt_est(c.iqm.get(m), m) for m, _ in TABLE_METRICS])
    lines += ["Mean over seeds [95 % stratified-bootstrap CI]; rates are over the evaluation episodes; "
              "the final return is the evaluation's, the training return is the mean over the last "
              f"{FINAL_WINDOW} iterations' rollout episodes.", ""]
    lines += markdown_table(header, rows)
    lines += _unflagged_lines(cells)
    if task_spec_of(env) is None:  # an env the suite knows no goal, trap or obstacle of
        lines += [f"`{env}` has no TaskSpec: success, trap and collision count only the env's own "
                  "`is_success` / `is_trap` / `is_collision` flags in each episode's final info (0 for an env "
                  "that sets none), timeout its time-limit truncation.", ""]
    lines += ["Interquartile mean (IQM) [95 % CI]:", ""]
    lines += markdown_table(["baseline", "n"] + [label for _, label in TABLE_METRICS], iqm_rows)
    lines += poi_lines(cells)
    lines += diagnostic_lines(env, diagnostics, own)
    lines += variance_lines(env, variance)
    for fig in figures:
        if fig.env != env:
            continue
        lines += [f"### {fig.title}", ""]
        if fig.path:
            lines += [f"![{fig.title}, {env}](figures/{fig.path})", ""]
            if fig.caption:
                lines += [f"*{fig.caption}*", ""]
        else:
            lines += [f"Not drawn: {fig.skipped}.", ""]
    return lines


def poi_lines(cells: list[CellSummary]) -> list[str]:
    lines = [f"### Probability of improvement over `{REFERENCE}`", ""]
    if not any(c.baseline == REFERENCE and c.n_trials for c in cells):
        return [*lines, f"Not computed: the run has no complete `{REFERENCE}` trials on this env.", ""]
    others = [c for c in cells if c.baseline != REFERENCE]
    if not others:
        return [*lines, f"Not computed: no baseline other than `{REFERENCE}`.", ""]
    lines += [f"P(X > {REFERENCE}) over pairs of seeds (0.5 = no difference) [95 % CI]; beside it the seeds per "
              f"arm at which this comparison would have its CI off 0.5 with {TARGET_POWER:.0%} power if our "
              "per-seed values were the truth (✓: this grid has them; see the method below):", ""]
    ref = next(c for c in cells if c.baseline == REFERENCE)

    def power(c: CellSummary, k: str) -> str:
        return needed_text(c.poi_seeds.get(k), min(c.n_trials, ref.n_trials)) if k in c.poi else "–"

    rows = [[f"**{c.baseline}**"] + [x for k in POI_METRICS for x in (fmt_est(c.poi.get(k), "poi"), power(c, k))]
            for c in others]
    return lines + markdown_table(["baseline", "final success rate", "seeds/arm", "final return", "seeds/arm"], rows)


def diagnostic_lines(env: str, diagnostics: pd.DataFrame | None,
                     own: Mapping[str, Mapping[str, str]] | None = None) -> list[str]:
    rows = diagnostics[diagnostics["env"] == env] if diagnostics is not None and len(diagnostics) else None
    if rows is None or rows.empty:
        return []
    shown = [(column, label) for _, column, label in DIAGNOSTIC_METRICS if rows[column].notna().any()]
    lines = ["### Baseline diagnostics", "",
             "Raw advantage A = G^λ − b before PPO's normalisation, the share of it that is positive and the rollout "
             "return, then each baseline's own diagnostics: per-iteration values averaged over the first and the "
             "last tenth of the iterations, then over the seeds (`diagnostics.csv`).", ""]
    table = [[f"**{r['baseline']}**", f"{r['window']} ({r['iterations']})"]
             + [f"{r[c]:.2f}" if c == "advantage_frac_positive" else fmt(r[c], c)
                for c, _ in shown] for _, r in rows.iterrows()]
    lines += markdown_table(["baseline", "iterations", *[label for _, label in shown]], table)
    for baseline, keys in (own or {}).items():
        mine = rows[rows["baseline"] == baseline]
        keys = {k: label for k, label in keys.items() if k in mine and mine[k].notna().any()}
        if mine.empty or not keys:
            continue
        lines += [f"Own diagnostics of **{baseline}**:", ""]
        lines += markdown_table(["iterations", *keys.values()],
                        [[f"{r['window']} ({r['iterations']})", *(significant(r[k]) for k in keys)]
                         for _, r in mine.iterrows()])
    return lines + value_gap_lines(rows)


def variance_lines(env: str, frame: pd.DataFrame | None) -> list[str]:
    """The "Control variates" table of one env (``report.variance``)."""
    rows = frame[frame["env"] == env] if frame is not None and len(frame) else None
    if rows is None or rows.empty:
        return []
    lines = ["### Control variates: Var(A)/Var(Â)", "",
             "Per seed, the advantage variance the updates carried against plain GAE's, pooled over the first and "
             "the last third of the iterations (Σ Var(A) / Σ Var(Â)); mean over seeds, and how many seeds lie above "
             "1. Below 1 the control variate reduced the variance; *inflating variance* marks a last third above 1 "
             "(`variance.csv`).", ""]
    table = [[f"**{r['baseline']}**", f"{r['n_trials']}",
              f"{_ratio(r['first_ratio'])} ({r['first_seeds_above_1']} > 1; it. {r['first_iterations']})",
              f"{_ratio(r['last_ratio'])} ({r['last_seeds_above_1']} > 1; it. {r['last_iterations']})",
              f"*{r['status']}*" if r["status"] == INFLATING else str(r["status"])] for _, r in rows.iterrows()]
    return lines + markdown_table(["baseline", "n", "first third", "last third", "status"], table)


def _ratio(x: float) -> str:
    """A variance ratio to 3 decimals: near 1 the third digit is the result."""
    return f"{x:.3f}" if math.isfinite(x) else "–"


def aggregate_lines(aggregates: list[Aggregate], n_envs: int) -> list[str]:
    if not aggregates:
        return []
    lines = [f"## Success rate across all {n_envs} envs", "",
             "Runs × envs, bootstrap stratified over envs (baselines with the same number of complete seeds "
             "on every env):", ""]
    rows = [[f"**{a.baseline}**", str(a.n_runs), fmt_est(a.mean, "success_rate"), fmt_est(a.iqm, "success_rate")]
            for a in aggregates]
    return lines + markdown_table(["baseline", "seeds", "mean [95 % CI]", "IQM [95 % CI]"], rows)


def claim_lines(checks: list[ClaimCheck]) -> list[str]:
    if not checks:
        return []
    counts = {v: sum(c.verdict == v for c in checks) for v in ("agrees", "disagrees", "inconclusive")}
    lines = ["## The paper's claims beside ours", "",
             f"{len(checks)} claims declared by the experiment (`[[claim]]`): "
             + ", ".join(f"{n} {v}" for v, n in counts.items()) + ". Rules (`pgbaselines.report.claims`): "
             "a *value* agrees when our 95 % CI meets the paper's value (± its stated tolerance) **and** the CI's "
             f"half-width is within the claim's width rule (default {RATE_HALF_WIDTH} for a rate), disagrees when "
             "the CI misses it, and is inconclusive when it meets it but is wider; a bound (*below* / *above*) "
             "agrees when the CI lies entirely on its side; a relation (*greater* / *best*) agrees when every "
             "probability of improvement has its CI above 0.5 and disagrees when one lies below. A claim whose "
             f"data the run did not record, or with fewer than {MIN_SEEDS} seeds, is inconclusive. "
             "*Seeds to decide*: for a relation, the seeds per arm for 80 % power (method below); for a value, the "
             "seeds at which the CI would meet the width rule; for a bound, those at which the CI would clear it "
             "if the mean stayed (both: half-width ∝ 1/√n); ✓ when this grid has them.", ""]
    rows = [[c.id, f"`{c.env}`", c.claim, c.source, c.paper, c.ours, c.n, f"**{c.verdict}**", c.decide_at]
            for c in checks]
    lines += markdown_table(["claim", "env", "paper's words", "where", "paper", "ours [95 % CI]", "seeds", "verdict",
                     "seeds to decide"], rows)
    lines += [f"- `{c.id}`: {c.sentence}" for c in checks] + [""]
    return lines


def method_lines(reps: int, seed: int) -> list[str]:
    return [
        "## How the numbers are computed", "",
        f"- Confidence intervals: rliable's stratified bootstrap, percentile method, {reps:,} replicates, numpy "
        f"global RNG seeded with {seed} before every interval (rliable samples from it), so regenerating the "
        "report gives the same numbers.",
        "- Probability of improvement: rliable's `probability_of_improvement` (Mann–Whitney U / n_x n_y) with "
        "its independent stratified bootstrap interval.",
        f"- Seeds for {TARGET_POWER:.0%} power (`pgbaselines.report.power`): taking each arm's observed per-seed "
        f"values as the truth, {STUDIES} grids of n seeds per arm are drawn with replacement, each gets the "
        f"95 % percentile-bootstrap CI of P(X > Y) from {POWER_BOOTSTRAP} resamples, and the power is the share of "
        f"grids whose CI excludes 0.5; the table gives the smallest n of {', '.join(map(str, LADDER))} with power "
        f"≥ {TARGET_POWER:.0%} (bisection), '> {LADDER[-1]}' when none reaches it (equal observed values never do).",
        f"- Steps to {SUCCESS_THRESHOLD:.0%} success: env steps of the first periodic evaluation whose success "
        "rate is at least that; the median is over the seeds that reached it.",
        "- Only complete trials (result.json, progress.csv and eval.csv consistent with the config digest of the "
        "experiment) enter any number or figure.",
        "- Files: `trials.csv` (one row per complete trial, `counted` false for an excluded seed), "
        "`cell_curves.csv.gz` (gzip CSV; every progress.csv / eval.csv series summarised per cell and iteration "
        "over the seeds that count: n, mean, std, 5/25/50/75/95 % quantiles, 4 significant digits), "
        "`summary.csv` (the tables above), `diagnostics.csv` (the diagnostics tables), `variance.csv` (the "
        "control variates' table), `task_checks.csv` (initial-policy rates, V_oc acceptance). Every trial's "
        "own series, every digit, the saved models and each trial's config stay in the run folder named at the top "
        "(`<env>/<baseline>/seed-<k>/`: config.json, progress.csv, eval.csv, result.json, model.zip).",
        "",
    ]


def render(
    run: RunData, cells: list[CellSummary], aggregates: list[Aggregate], checks: list[ClaimCheck],
    figures: list[FigureResult], reps: int, seed: int, trial_seconds: float,
    extra: Mapping[str, list[str]] | None = None, diagnostics: pd.DataFrame | None = None,
    own_diagnostics: Mapping[str, Mapping[str, str]] | None = None, variance: pd.DataFrame | None = None,
) -> str:
    lines = header_lines(run, trial_seconds) + completeness_lines(run)
    lines += claim_lines(checks)
    for env in run.envs:
        lines += env_lines(env, cells, figures, diagnostics, own_diagnostics, variance)
        lines += list((extra or {}).get(env, []))
    lines += aggregate_lines(aggregates, len(run.envs))
    lines += method_lines(reps, seed)
    return "\n".join(lines).rstrip() + "\n"
