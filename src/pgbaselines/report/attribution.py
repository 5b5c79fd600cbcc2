"""``pgbaselines attribute FOLDER [FOLDER …]``: what the evidence attributes to the OC-information arms.

Each folder is a run folder or a report folder, read as ``compare`` reads it (``compare.read_side``:
the trials that count); a label names it. Per task (env) the report gives:

- the MPC ceiling line(s) of ``--ceiling`` (a folder of ``oc-value --closed-loop`` JSON results):
  the goal / collision / trap / timeout rates of the closed-loop MPC with their 95 % Wilson
  intervals as the result stores them, and the re-plan interval — what the OC information itself
  achieves on the task when it is flown, not learnt from;
- one row per (folder label, arm): every cell found except those ``--exclude`` names, the reference
  arm (``--reference``, default ``vpi``) of every folder first, then each folder's other arms in
  their order; n seeds; success / trap (where the env has a trap) / collision / timeout rates and
  the final (evaluation) return as mean [95 % bootstrap CI] (``stats.column_estimates``, rliable's
  bootstrap over seeds, ``compare.BOOTSTRAP_REPS`` replicates, seed ``compare.SEED``);
  P(arm > reference) on the success rate with rliable's interval (``stats.probability_of_improvement``)
  against the reference **of the same folder only** (same seeds, same revision; a folder without the
  reference says so instead, never a P across folders); and the value-against-return gap V − G
  before collisions and before timeouts (``value_gap_collision`` / ``value_gap_timeout`` of the
  last window: a report folder's ``diagnostics.csv``, a run folder's ``diagnostics.diagnostics_frame``;
  blank when not recorded). An arm marked *OC* uses the OC information: the cell ``oc``, a cell
  whose registered baseline requires the env's TaskSpec (``Baseline.requires_task_spec``, asked of
  the registry through the run folder's alias (``use``) or the cell's name), or, in a report
  folder, a cell whose V_oc the report checked (a ``v_oc_acceptance`` row of ``task_checks.csv``).

"What the evidence attributes": one paragraph per paper claim (``[[claim]]`` tables of ``--claims``,
an experiment name or file, else of the first run folder that declares any; read by
``run.claims.parse_claims``), each sentence produced by one rule:

1. the paper's value (``report.claims.paper_text``) and, per folder, the reference's and every other
   arm's mean [95 % CI] of the claim's quantity (``report.claims.claim_values_by_seed``; a report
   folder holds final values only, so a claim on a series or a baseline's figure is *not recorded*
   there);
2. control — the paper's control value is the ``value`` claim on the reference arm with the same
   env, quantity and source of values (the claim itself when it is about the reference). The control
   arm reproduces it in a folder when that folder's reference CI meets [value − tolerance, value +
   tolerance]; where it does not: "part of the gap is the task" (our plain PPO is not the paper's
   on this task, so not all of a gap between an arm and the paper is the arm's). No such claim: said.
3. the paper's value in our arms — a ``value`` claim: the arms whose CI meets the paper's value (±
   tolerance); a bound (``below`` / ``above``): the arms whose CI lies entirely on the paper's side;
   a relation (``greater`` / ``best``): per folder holding all its arms, P(baseline > other) with its
   CI, *supported* above 0.5, *contradicted* below, else *undecided*;
4. the single change that moves the OC arm most — the OC arm is the cell ``oc`` of the first folder
   that has one on the env; every other OC arm of any folder and every other folder's ``oc`` is a
   change; for each, the difference of means (change − OC arm) with a 95 % percentile bootstrap of
   independent resamples (``compare.bootstrap_difference``); the change named is the one with the
   largest |difference| among those whose interval excludes 0 (none: said, with the largest
   |difference| seen). Across folders the seeds are independent draws and the code may differ.

It writes ``attribution.md`` and ``attribution.csv`` (the tables' numbers) into ``--out``, built
beside it and swapped in whole; nothing in the input folders changes. Bad input (a missing folder,
one without trials, labels that do not match the folders, an unreadable ceiling, ``--out`` inside or
holding an input folder) is one ``ConfigError`` line and nothing is written.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pgbaselines.core.atomic_io import atomic_write_text, replaced_folder
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.core.limits import load_json
from pgbaselines.report.analysis import REFERENCE
from pgbaselines.report.build import has_trap
from pgbaselines.report.claims import NotRecorded, claim_values_by_seed, paper_text, quantity_label
from pgbaselines.report.compare import (
    BOOTSTRAP_REPS,
    SEED,
    Side,
    bootstrap_difference,
    check_labels,
    check_out,
    read_csv,
    read_side,
)
from pgbaselines.report.markdown import fmt_est, markdown_table
from pgbaselines.report.numbers import fmt, significant
from pgbaselines.report.stats import Estimate, column_estimates, probability_of_improvement
from pgbaselines.run.claims import Claim, parse_claims
from pgbaselines.run.portable import portable_path
from pgbaselines.run.store import git_revision
from pgbaselines.run.trial_config import ALIAS_KEY

MARKER = "attribution.md"
OC_ARM = "oc"
RATES = (("success_rate", "success"), ("trap_rate", "trap"), ("collision_rate", "collision"),
         ("timeout_rate", "timeout"))
METRICS = (*RATES, ("final_return", "final return"))
GAPS = (("value_gap_collision", "V − G before collisions"), ("value_gap_timeout", "V − G before timeouts"))
CEILING_OUTCOMES = ("goal", "collision", "trap", "timeout")


@dataclass(frozen=True)
class Folder:
    """One input folder: its trials (``Side``), its run (run folders only), the last window's value
    gaps per (env, arm) and the arms that use the OC information."""

    side: Side
    run: Any  # report.load.RunData of a run folder, None for a report folder
    gaps: dict[tuple[str, str], dict[str, float]]
    oc_arms: frozenset[str]

    @property
    def label(self) -> str:
        return self.side.label

    def arms(self, env: str) -> list[str]:
        return list(dict.fromkeys(self.side.trials.loc[self.side.trials["env"] == env, "baseline"]))

    def cell(self, env: str, arm: str) -> pd.DataFrame:
        trials = self.side.trials
        return trials[(trials["env"] == env) & (trials["baseline"] == arm)].sort_values("seed")


# ---- reading -------------------------------------------------------------------------------------
def _numeric_rates(trials: pd.DataFrame) -> pd.DataFrame:
    trials = trials.copy()
    for metric, _ in METRICS:
        trials[metric] = pd.to_numeric(trials[metric], errors="coerce") if metric in trials else math.nan
    return trials


def _last_gaps(frame: pd.DataFrame) -> dict[tuple[str, str], dict[str, float]]:
    if not {"env", "baseline", "window"} <= set(frame.columns):
        return {}
    rows = frame[frame["window"].astype(str) == "last"]
    return {(str(r["env"]), str(r["baseline"])): {c: float(pd.to_numeric(r.get(c), errors="coerce"))
                                                  for c, _ in GAPS if c in frame.columns}
            for _, r in rows.iterrows()}


def _gaps(folder: Path, run: Any) -> dict[tuple[str, str], dict[str, float]]:
    if run is not None:
        from pgbaselines.report.diagnostics import diagnostics_frame

        return _last_gaps(diagnostics_frame(run))
    path = folder / "diagnostics.csv"
    return _last_gaps(read_csv(path, "CSV")) if path.is_file() else {}


def oc_arms(folder: Path, trials: pd.DataFrame, run: Any) -> frozenset[str]:
    """The cells of ``trials`` that use the OC information (the module docstring says how they are told)."""
    from pgbaselines.baselines import available_baselines  # the registry: which class needs the TaskSpec

    classes = available_baselines()
    names = set(trials["baseline"])
    registered = {b: b for b in names}
    if run is not None:
        registered |= {b: str((cfg.get("baseline_config") or {}).get(ALIAS_KEY, b))
                       for (_, b, _), cfg in run.planned.items()}
    oc = {b for b in names if getattr(classes.get(registered[b]), "requires_task_spec", False)}
    checks = folder / "task_checks.csv"
    if run is None and checks.is_file():
        frame = read_csv(checks, "CSV")
        if {"kind", "baseline"} <= set(frame.columns):
            oc |= set(frame.loc[frame["kind"].astype(str) == "v_oc_acceptance", "baseline"].astype(str)) & names
    return frozenset(oc | ({OC_ARM} & names))


def read_folder(path: Path, label: str) -> Folder:
    if not Path(path).is_dir():
        raise ConfigError(f"{path} is not a folder; give run folders (`pgbaselines run`) or report folders")
    side = read_side(Path(path), label)
    if not len(side.trials):
        raise ConfigError(f"{path}: no trials that count; give a run or report folder with complete trials")
    side = Side(side.label, side.folder, _numeric_rates(side.trials), side.curves, side.digests, side.revisions)
    run = None
    if side.is_run:
        from pgbaselines.report.load import load_run

        run = load_run(Path(path))
    return Folder(side, run, _gaps(Path(path), run), oc_arms(Path(path), side.trials, run))


def _ceiling_problem(data: Any) -> str:
    if not isinstance(data, dict):
        return "not a JSON object"
    if not isinstance(data.get("env_id"), str):
        return "no env_id"
    replan, episodes = data.get("replan"), data.get("episodes")
    if isinstance(replan, bool) or not isinstance(replan, int | float) or not replan > 0:
        return "replan is not a positive number of seconds"
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        return "episodes is not a positive integer"
    rates, intervals = data.get("rates"), data.get("intervals")
    for outcome in CEILING_OUTCOMES:
        rate = rates.get(outcome) if isinstance(rates, dict) else None
        ends = intervals.get(outcome) if isinstance(intervals, dict) else None
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0 <= rate <= 1:
            return f"rates.{outcome} is not a fraction in [0, 1]"
        if (not isinstance(ends, list) or len(ends) != 2
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in ends)):
            return f"intervals.{outcome} is not [low, high]"
    return ""


def read_ceilings(folder: Path) -> list[dict[str, Any]]:
    """Every ``oc-value --closed-loop`` result in ``folder`` (``*.json``, name order), checked."""
    folder = Path(folder)
    paths = sorted(folder.glob("*.json")) if folder.is_dir() else []
    if not paths:
        raise ConfigError(f"--ceiling {folder}: not a folder of JSON files; give a folder of "
                          "`oc-value --closed-loop` results, e.g. reports/oc-ceiling")
    out = []
    for path in paths:
        try:
            data = load_json(path)
        except FileNotFoundError:
            raise ConfigError(f"--ceiling {path}: not a readable file") from None
        if problem := _ceiling_problem(data):
            raise ConfigError(f"--ceiling {path}: not an `oc-value --closed-loop` result ({problem})")
        out.append({**data, "file": path.name})
    return sorted(out, key=lambda d: (d["env_id"], float(d["replan"]), d["file"]))


# ---- the table -----------------------------------------------------------------------------------
_ESTIMATES: dict[tuple[bytes, int], Estimate] = {}


def mean_ci(values: np.ndarray, reps: int) -> Estimate:
    """Mean [95 % CI] of one arm's per-seed values (``stats.column_estimates``, one column, seed
    ``SEED``): the same values give the same interval in the table and in every claim paragraph."""
    values = np.asarray(values, dtype=np.float64)
    key = (values.tobytes(), reps)
    if key not in _ESTIMATES:
        _ESTIMATES[key] = column_estimates(values[:, None], reps=reps, seed=SEED)[0][0]
    return _ESTIMATES[key]


def _ordered(folders: Sequence[Folder], env: str, reference: str) -> list[tuple[Folder, str]]:
    first = [(f, reference) for f in folders if reference in f.arms(env)]
    return first + [(f, a) for f in folders for a in f.arms(env) if a != reference]


def _poi(folder: Folder, env: str, arm: str, reference: str, reps: int) -> Estimate | str:
    if arm == reference:
        return "reference"
    if reference not in folder.arms(env):
        return f"—, no {reference} in this folder"
    x = folder.cell(env, arm)["success_rate"].dropna().to_numpy(np.float64)
    y = folder.cell(env, reference)["success_rate"].dropna().to_numpy(np.float64)
    return probability_of_improvement(x, y, reps=reps, seed=SEED)


def arm_row(folder: Folder, env: str, arm: str, reference: str, reps: int) -> dict[str, Any]:
    cell = folder.cell(env, arm)
    means = [mean_ci(cell[m].to_numpy(np.float64), reps) for m, _ in METRICS]
    row: dict[str, Any] = {"env": env, "label": folder.label, "arm": arm, "oc_arm": arm in folder.oc_arms,
                           "n": len(cell)}
    for (metric, _), est in zip(METRICS, means, strict=True):
        row |= {f"{metric}_mean": est.value, f"{metric}_ci_low": est.low, f"{metric}_ci_high": est.high}
    poi = _poi(folder, env, arm, reference, reps)
    estimate = poi if isinstance(poi, Estimate) else Estimate.missing()
    row |= {"poi_success": estimate.value, "poi_success_ci_low": estimate.low, "poi_success_ci_high": estimate.high,
            "poi_note": "" if isinstance(poi, Estimate) else poi}
    gaps = folder.gaps.get((env, arm), {})
    return row | {column: gaps.get(column, math.nan) for column, _ in GAPS}


def _estimate(row: dict[str, Any], metric: str) -> Estimate:
    return Estimate(row[f"{metric}_mean"], row[f"{metric}_ci_low"], row[f"{metric}_ci_high"])


def _table_lines(rows: list[dict[str, Any]], trap: bool, reference: str) -> list[str]:
    shown = [(m, label) for m, label in METRICS if trap or m != "trap_rate"]
    header = ["folder", "arm", "n", *[label for _, label in shown], f"P(arm > {reference}) on success [95 % CI]",
              *[label for _, label in GAPS]]
    table = []
    for r in rows:
        poi = r["poi_note"] or fmt_est(Estimate(r["poi_success"], r["poi_success_ci_low"], r["poi_success_ci_high"]),
                                       "poi")
        gaps = ["" if not math.isfinite(r[c]) else significant(r[c]) for c, _ in GAPS]
        table.append([r["label"], f"`{r['arm']}`" + (" *OC*" if r["oc_arm"] else ""), str(r["n"]),
                      *[fmt_est(_estimate(r, m), m) for m, _ in shown], poi, *gaps])
    return markdown_table(header, table)


def ceiling_line(result: dict[str, Any], trap: bool) -> str:
    outcomes = [o for o in CEILING_OUTCOMES if trap or o != "trap"]
    parts = [f"{o} {fmt_est(Estimate(float(result['rates'][o]), *map(float, result['intervals'][o])), f'{o}_rate')}"
             for o in outcomes]
    return (f"- MPC ceiling, re-plan every {float(result['replan']):g} s, {result['episodes']} episodes "
            f"(`{result['file']}`): " + ", ".join(parts))


def _env_lines(env: str, rows: list[dict[str, Any]], ceilings: list[dict[str, Any]] | None, trap: bool,
               reference: str) -> list[str]:
    lines = [f"## `{env}`", ""]
    if ceilings is not None:
        mine = [c for c in ceilings if c["env_id"] == env]
        lines += [ceiling_line(c, trap) for c in mine] or ["- MPC ceiling: none for this env in --ceiling"]
        lines.append("")
    return lines + _table_lines(rows, trap, reference)


# ---- the claims ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class ArmValues:
    """One (folder, arm)'s per-seed values of a claim's quantity and their mean [95 % CI]."""

    folder: Folder
    arm: str
    values: np.ndarray
    estimate: Estimate

    @property
    def name(self) -> str:
        return f"{self.folder.label}:{self.arm}"


def load_claims(folders: Sequence[Folder], source: str | None) -> tuple[tuple[Claim, ...], str]:
    """The claims of ``source`` (an experiment name or file) if given, else of the first run folder
    that declares any; with where they come from."""
    if source is not None:
        from pgbaselines.run.config import experiment_from_document, load_document

        document = load_document(source)
        exp = experiment_from_document(document)
        return parse_claims(document, exp.envs, exp.baselines), f"experiment `{source}` (--claims)"
    for f in folders:
        if f.run is not None and (found := parse_claims(f.run.document, f.run.envs, f.run.baselines)):
            return found, f"the experiment.toml of run folder `{f.label}`"
    return (), ""


def _arm_values(claim: Claim, folders: Sequence[Folder], reference: str,
                reps: int) -> tuple[list[ArmValues], list[str]]:
    found: list[ArmValues] = []
    missing: dict[str, list[str]] = {}
    for folder, arm in _ordered(folders, claim.env, reference):
        try:
            if folder.run is None and claim.of != "final":
                raise NotRecorded(f"a report folder holds final values only; this claim reads of = {claim.of!r}")
            values = claim_values_by_seed(folder.run, folder.side.trials, claim, arm)[0].to_numpy(np.float64)
        except NotRecorded as why:
            missing.setdefault(str(why), []).append(f"`{folder.label}:{arm}`")
            continue
        estimate = mean_ci(values, reps)
        found.append(ArmValues(folder, arm, values, estimate))
    return found, [f"{', '.join(arms)}: {why}" for why, arms in missing.items()]


def _metric(claim: Claim) -> str:
    return "claim_rate" if claim.is_rate else "claim"


def _meets(e: Estimate, value: float, tolerance: float) -> bool:
    return bool(e.low <= value + tolerance and e.high >= value - tolerance)


def _values_sentence(arms: list[ArmValues], reference: str, metric: str) -> str:
    ref = [f"{a.folder.label} {fmt_est(a.estimate, metric)} (n = {len(a.values)})" for a in arms if a.arm == reference]
    others = [f"`{a.name}` {fmt_est(a.estimate, metric)} (n = {len(a.values)})" for a in arms if a.arm != reference]
    text = f"Ours, the reference `{reference}`: " + ("; ".join(ref) or "in no folder") + "."
    return text + (f" The other arms: {'; '.join(others)}." if others else "")


def control_claim(claim: Claim, claims: Sequence[Claim], reference: str) -> Claim | None:
    """The paper's value of the claim's quantity for the reference arm: a ``value`` claim on the
    reference with the same env, quantity and source of values (the claim itself if it is one)."""
    def same(c: Claim) -> bool:
        keys = ("env", "metric", "minus", "of", "iterations", "early", "late")
        return c.kind == "value" and c.baseline == reference and all(getattr(c, k) == getattr(claim, k) for k in keys)

    return claim if same(claim) else next((c for c in claims if same(c)), None)


def _control_sentence(claim: Claim, claims: Sequence[Claim], arms: list[ArmValues], reference: str) -> str:
    control = control_claim(claim, claims, reference)
    if control is None:
        return (f"Control: the paper states no value of this quantity for `{reference}` on this env, so the task's "
                "share of a gap cannot be told apart.")
    stated = f"the paper's `{reference}` value {paper_text(control)} (`{control.id}`, {control.source})"
    refs = [a for a in arms if a.arm == reference]
    if not refs:
        return f"Control: no folder has a `{reference}` value to set against {stated}."
    missed = [a.folder.label for a in refs if not _meets(a.estimate, control.value, control.tolerance)]
    if not missed:
        return f"Control: the control arm reproduces {stated}: its CI meets it in every folder."
    return (f"Control: the control arm does not reproduce {stated} in {', '.join(missed)} (its CI misses it): "
            "part of the gap is the task.")


def _relation_sentence(claim: Claim, arms: list[ArmValues], reps: int) -> str:
    by = {(a.folder.label, a.arm): a for a in arms}
    parts = []
    for label in dict.fromkeys(a.folder.label for a in arms):
        if not all((label, b) in by for b in (claim.baseline, *claim.than)):
            continue
        for other in claim.than:
            e = probability_of_improvement(by[label, claim.baseline].values, by[label, other].values, reps=reps,
                                           seed=SEED)
            verdict = "supported" if e.low > 0.5 else "contradicted" if e.high < 0.5 else "undecided"
            parts.append(f"{label}: P({claim.baseline} > {other}) = {fmt_est(e, 'poi')}, {verdict}")
    if not parts:
        return f"The relation: no folder holds all of {', '.join((claim.baseline, *claim.than))} with values."
    return "The relation, within each folder: " + "; ".join(parts) + "."


def _paper_in_ours(claim: Claim, arms: list[ArmValues], metric: str, reps: int) -> str:
    if claim.is_relation:
        return _relation_sentence(claim, arms, reps)
    if claim.kind == "value":
        hits = [f"`{a.name}`" for a in arms if _meets(a.estimate, claim.value, claim.tolerance)]
        if hits:
            return f"The paper's value {paper_text(claim)} lies in the CI of {', '.join(hits)}."
        near = min(arms, key=lambda a: abs(a.estimate.value - claim.value))
        return (f"No arm's CI contains the paper's value {paper_text(claim)} (nearest mean: `{near.name}` "
                f"{fmt_est(near.estimate, metric)}).")
    below = claim.kind == "below"
    hits = [f"`{a.name}`" for a in arms if (a.estimate.high < claim.value if below else a.estimate.low > claim.value)]
    side = f"entirely {claim.kind} {fmt(claim.value, metric)}"
    return f"CIs {side}: {', '.join(hits)}." if hits else f"No arm's CI lies {side}."


def _change_sentence(arms: list[ArmValues], metric: str) -> str:
    base = next((a for a in arms if a.arm == OC_ARM), None)
    if base is None:
        return f"Change: no `{OC_ARM}` arm with a value on this env, so no change to attribute."
    changes = [a for a in arms if a is not base and a.arm in a.folder.oc_arms and len(a.values) >= 2]
    if not changes or len(base.values) < 2:
        return f"Change: no other OC arm (with ≥ 2 seeds) to set against `{base.name}`."
    diffs = [(a, float(a.values.mean() - base.values.mean()),
              bootstrap_difference(base.values, a.values, np.random.default_rng(SEED))) for a in changes]
    moving = [d for d in diffs if d[2][0] > 0 or d[2][1] < 0]
    a, diff, (low, high) = max(moving or diffs, key=lambda d: abs(d[1]))
    delta = f"`{a.name}` − `{base.name}` = {fmt_est(Estimate(diff, low, high), metric)}"
    if not moving:
        return (f"Change: no single change moves `{base.name}` by an interval that excludes 0 (the largest "
                f"|difference|: {delta}).")
    return f"Change: the single change that moves `{base.name}` most is `{a.name}`: {delta}."


def claim_paragraph(claim: Claim, claims: Sequence[Claim], folders: Sequence[Folder], reference: str,
                    reps: int) -> list[str]:
    arms, missing = _arm_values(claim, folders, reference, reps)
    head = [f"### `{claim.id}` — `{claim.env}`", ""]
    subject = f"{quantity_label(claim)}: " if claim.is_relation else f"{quantity_label(claim)} of `{claim.baseline}` "
    paper = f"The paper ({claim.source}, “{claim.text}”): {subject}{paper_text(claim)}."
    if not arms:
        why = "; ".join(missing) or f"no folder has trials on {claim.env}"
        return [*head, f"{paper} Not attributable from these folders: {why}.", ""]
    metric = _metric(claim)
    sentences = [paper, _values_sentence(arms, reference, metric), _control_sentence(claim, claims, arms, reference),
                 _paper_in_ours(claim, arms, metric, reps), _change_sentence(arms, metric)]
    if missing:
        sentences.append(f"Not recorded: {'; '.join(missing)}.")
    return [*head, " ".join(sentences), ""]


RULES = (
    "Each sentence below comes from one rule (`pgbaselines.report.attribution`): **values** — the claim's "
    "quantity per seed, mean [95 % bootstrap CI] per folder and arm (a report folder holds final values only); "
    "**control** — the paper's control value is its `value` claim on the reference arm with the same env and "
    "quantity; the control arm reproduces it where the reference's CI meets it (± the claim's tolerance), and "
    "where it does not, part of the gap is the task; **the paper in ours** — a value: the arms whose CI meets it; "
    "a bound: the arms whose CI lies entirely on its side; a relation: P(X > Y) within each folder, supported "
    "when its CI lies above 0.5, contradicted below, else undecided; **change** — against the first folder's "
    f"`{OC_ARM}` arm, every other OC arm and every other folder's `{OC_ARM}`: the difference of means with a 95 % "
    "percentile bootstrap of independent resamples; named is the largest |difference| whose interval excludes 0 "
    "(across folders the seeds are independent draws and the code may differ)."
)


# ---- the files -----------------------------------------------------------------------------------
def _excluded(folders: list[Folder], exclude: Sequence[str]) -> list[Folder]:
    """``folders`` without the cells ``exclude`` names (``ARM`` in every folder, ``LABEL:ARM`` in one);
    a name that matches no cell is a ``ConfigError``."""
    drop: set[tuple[str, str]] = set()
    for item in exclude:
        label, _, arm = item.rpartition(":")
        hits = {(f.label, arm) for f in folders
                if (not label or f.label == label) and arm in set(f.side.trials.baseline)}
        if not hits:
            cells = sorted({f"{f.label}:{b}" for f in folders for b in f.side.trials.baseline})
            raise ConfigError(f"--exclude {item!r} matches no cell; cells: {', '.join(cells)}")
        drop |= hits
    out = []
    for f in folders:
        keep = ~f.side.trials["baseline"].isin({arm for label, arm in drop if label == f.label})
        side = Side(f.label, f.side.folder, f.side.trials[keep], f.side.curves, f.side.digests, f.side.revisions)
        out.append(Folder(side, f.run, f.gaps, f.oc_arms))
    return out


def _header_lines(folders: list[Folder], out: Path, reference: str, ceiling: Path | None,
                  claims_from: str, reps: int) -> list[str]:
    lines = ["# What the evidence attributes to the OC-information arms", ""]
    for f in folders:
        kind = "run folder, code " + ", ".join(f.side.revisions) if f.side.is_run else "report folder"
        shown = portable_path(os.path.abspath(f.side.folder), out, "OUT")
        lines.append(f"- {f.label}: `{shown}` ({kind}; {len(f.side.trials)} trials that count)")
    if ceiling is not None:
        lines.append(f"- MPC ceilings: `{portable_path(os.path.abspath(ceiling), out, 'OUT')}`")
    lines += [f"- claims: {claims_from or 'none (no run folder declares [[claim]] tables and no --claims)'}",
              f"- reference arm: `{reference}`; written by `pgbaselines attribute` at git revision `{git_revision()}`",
              "", "Per env: the MPC ceiling (the closed-loop MPC's outcome rates with their 95 % Wilson "
              "intervals), then one row per folder and arm, mean [95 % bootstrap CI] over seeds of the final "
              f"deterministic evaluation ({reps:,} replicates, seed {SEED}); P(arm > {reference}) on "
              f"success over pairs of seeds with rliable's interval, against the `{reference}` of the same folder "
              "only (same seeds, same revision), never across folders; V − G: the value the advantage compares "
              "returns with minus the Monte-Carlo return over the last steps before collisions / timeouts, last "
              "window of the diagnostics (blank: not recorded). *OC*: an arm that uses the OC information.", ""]
    return lines


def _document(folders: list[Folder], out: Path, reference: str, ceiling: Path | None, ceilings: list[dict] | None,
              claims: tuple[Claim, ...], claims_from: str, reps: int) -> tuple[str, pd.DataFrame]:
    lines = _header_lines(folders, out, reference, ceiling, claims_from, reps)
    trials = pd.concat([f.side.trials for f in folders], ignore_index=True)
    rows: list[dict[str, Any]] = []
    for env in dict.fromkeys(trials["env"]):
        mine = [arm_row(f, env, arm, reference, reps) for f, arm in _ordered(folders, env, reference)]
        lines += _env_lines(env, mine, ceilings, has_trap(env, trials), reference)
        rows += mine
    lines += ["## What the evidence attributes", "", RULES, ""]
    if not claims:
        lines += ["No claims to attribute: give a run folder whose experiment declares `[[claim]]` tables, or "
                  "--claims EXPERIMENT.", ""]
    for claim in claims:
        lines += claim_paragraph(claim, claims, folders, reference, reps)
    return "\n".join(lines).rstrip() + "\n", pd.DataFrame(rows)


def write_attribution(folders: list[Path], out: Path, labels: list[str] | None = None, ceiling: Path | None = None,
                      reference: str = REFERENCE, exclude: Sequence[str] = (), claims: str | None = None,
                      reps: int = BOOTSTRAP_REPS) -> Path:
    """The attribution report of ``folders`` into ``out``; returns ``out / "attribution.md"``."""
    labels = list(labels) if labels else [Path(f).name for f in folders]
    if not folders or len(labels) != len(folders):
        raise ConfigError(f"give at least one folder and one --label per folder, got {len(folders)} folder(s) and "
                          f"{len(labels)} label(s)")
    check_labels(labels)
    for folder in folders:
        if not Path(folder).is_dir():
            raise ConfigError(f"{folder} is not a folder; give run folders (`pgbaselines run`) or report folders")
    check_out([*folders, *([ceiling] if ceiling is not None else [])], out, "attribution/")
    read = _excluded([read_folder(Path(f), label) for f, label in zip(folders, labels, strict=True)], exclude)
    if not any(reference in set(f.side.trials.baseline) for f in read):
        raise ConfigError(f"--reference {reference!r} is a cell of no folder; give the control arm's name")
    ceilings = read_ceilings(ceiling) if ceiling is not None else None
    found, claims_from = load_claims(read, claims)
    text, table = _document(read, Path(out), reference, ceiling, ceilings, found, claims_from, reps)
    with replaced_folder(out, marker=MARKER) as new:
        atomic_write_text(new / "attribution.csv", table.to_csv(index=False, float_format="%.6g"))
        atomic_write_text(new / MARKER, text)
    return Path(out) / MARKER
