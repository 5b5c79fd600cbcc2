"""Calibration of a task's open choices against the control arm (plain PPO), never against OC.

A plan (TOML, ``experiments/calibration/``) names the experiment whose budget and PPO
settings the control arm uses, the control baseline, its seeds, per env the paper's own figures
for the control arm, and the candidates: env configs that differ only in choices the paper and
the authors' code leave open. For every candidate:

1. the random-policy probe (``random_probe``): outcome rates of the untrained policy;
2. if the env's precondition holds (initial policy reaches the goal in ≥ ``min_random_goal`` of
   the episodes, and the trap more often than the goal where ``random_trap_above_goal``), the
   control arm is trained on every seed (a run folder per candidate, resumable);
3. the rule: among the eligible candidates of an env (precondition met, every seed complete,
   not an ablation) the one whose mean final evaluation is nearest the targets,
   d = |success − target_success| + |trap − target_trap|; ties go to the first listed. Every
   figure has its 95 % interval over seeds, and each eligible candidate is compared with the
   pick: the two cannot be told apart when the interval of their difference in d contains 0
   (``calibration_stats``; the report: ``calibration_report``).

Ablation candidates repeat a base candidate with other PPO settings, to measure each setting's
effect on the control arm; they are reported, never picked. Every candidate appears in the
report, passed or not, with its figures.
"""

from __future__ import annotations

import importlib.resources
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pgbaselines.core.atomic_io import check_folder_target, make_folder
from pgbaselines.core.config_tools import build_config, doc_field
from pgbaselines.core.limits import load_json, load_toml
from pgbaselines.run.claims import CLAIM_KEY, EXCLUDED_KEY
from pgbaselines.run.config import ConfigError, experiment_from_document, load_document
from pgbaselines.run.invocation_log import read_invocations
from pgbaselines.run.store import atomic_write_json
from pgbaselines.tools.calibration_report import write_calibration_report
from pgbaselines.tools.calibration_stats import difference, intervals, per_seed

PACKAGED_PLANS = "pgbaselines.experiments"
PLAN_FOLDER = "calibration"


@dataclass(frozen=True)
class EnvTarget:
    """The paper's figures for the control arm on one env, and the probe's precondition."""

    id: str = doc_field(doc="env id")
    target_success: float = doc_field(doc="the paper's goal rate of the control arm [fraction of episodes]")
    target_trap: float = doc_field(0.0, "the paper's trap rate of the control arm [fraction of episodes]")
    min_random_goal: float = doc_field(0.0, "least goal rate of the random policy for the probe to pass [fraction]")
    random_trap_above_goal: bool = doc_field(
        False, "the probe needs the random policy to be trapped more often than it reaches the goal")
    source: str = doc_field("", "where the targets come from (paper table / text)")


@dataclass(frozen=True)
class Candidate:
    name: str = doc_field(doc="candidate name (a folder of the calibration run)")
    env: str = doc_field(doc="env id the candidate is for")
    config: Mapping[str, Any] = doc_field(doc="env config keys of the candidate", factory=dict)
    ppo: Mapping[str, Any] = doc_field(doc="PPO keys of the candidate", factory=dict)
    ablation_of: str | None = doc_field(None, "an ablation: this base candidate with other PPO settings")
    note: str = doc_field("", "free text shown in the calibration table")


@dataclass(frozen=True)
class CalibrationPlan:
    name: str = doc_field(doc="plan name")
    experiment: str = doc_field(doc="packaged experiment or TOML path the candidates extend")
    control: str = doc_field("vpi", "baseline of the control arm")
    seeds: tuple[int, ...] = doc_field((0, 1, 2, 3, 4), "trial seeds of every candidate")
    random_episodes: int = doc_field(1000, "episodes of the random-policy probe per env")
    description: str = doc_field("", "free text")
    envs: tuple[EnvTarget, ...] = doc_field((), "the targets, one [[env]] table per env")
    candidates: tuple[Candidate, ...] = doc_field((), "the settings to try, one [[candidate]] table each")

    def target(self, env_id: str) -> EnvTarget:
        return next(t for t in self.envs if t.id == env_id)

    def candidate(self, name: str) -> Candidate:
        return next(c for c in self.candidates if c.name == name)


def packaged_plans() -> dict[str, Path]:
    root = importlib.resources.files(PACKAGED_PLANS) / PLAN_FOLDER
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def _tables(value: Any, path: Path, key: str) -> list[dict[str, Any]]:
    """A plan's array of tables (``[[env]]``, ``[[candidate]]``), each a table."""
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ConfigError(f"{path}: {key} must be an array of tables ([[{key}]] sections), got {type(value).__name__}")
    return value


def _strict(cls: type, data: Mapping[str, Any], where: str) -> Any:
    try:
        return build_config(cls, data)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None


def load_plan(source: str) -> CalibrationPlan:
    """A packaged plan name or a TOML path → a validated plan (unknown keys are errors)."""
    plans = packaged_plans()
    path = plans.get(source, Path(source))
    if not path.is_file():
        raise ConfigError(f"calibration plan {source!r} is neither packaged ({', '.join(sorted(plans))}) "
                          "nor an existing TOML file")
    doc = dict(load_toml(path))
    envs = tuple(_strict(EnvTarget, e, f"{path}: [[env]]") for e in _tables(doc.pop("env", []), path, "env"))
    cands = []
    for c in _tables(doc.pop("candidate", []), path, "candidate"):
        cands.append(_strict(Candidate, c, f"{path}: [[candidate]] {c.get('name', '?')!r}"))
    seeds = doc.get("seeds", [0, 1, 2, 3, 4])
    if not isinstance(seeds, list) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                              for s in seeds):
        raise ConfigError(f"{path}: seeds must be a list of non-negative integers, got {seeds!r}")
    doc["seeds"] = tuple(seeds)
    plan = _strict(CalibrationPlan, {**doc, "envs": envs, "candidates": tuple(cands)}, str(path))
    names = [c.name for c in plan.candidates]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: candidate names must be unique")
    known = {t.id for t in plan.envs}
    for c in plan.candidates:
        if c.env not in known:
            raise ConfigError(f"{path}: candidate {c.name!r}: env {c.env!r} has no [[env]] target ({', '.join(known)})")
        if c.ablation_of is not None and c.ablation_of not in names:
            raise ConfigError(f"{path}: candidate {c.name!r}: ablation_of {c.ablation_of!r} is not a candidate")
        if not c.name.replace("-", "").replace("_", "").isalnum():
            raise ConfigError(f"{path}: candidate {c.name!r}: use letters, digits, '-' and '_' only")
    if len(plan.seeds) < 1 or plan.random_episodes < 1:
        raise ConfigError(f"{path}: seeds and random_episodes must be non-empty / >= 1")
    return plan


def resolved(plan: CalibrationPlan, cand: Candidate) -> tuple[dict[str, Any], dict[str, Any]]:
    """(env config, PPO overrides) of a candidate; an ablation starts from its base's env config."""
    base = plan.candidate(cand.ablation_of) if cand.ablation_of else None
    env_cfg = {**(dict(base.config) if base else {}), **dict(cand.config)}
    return env_cfg, dict(cand.ppo)


def candidate_experiment(plan: CalibrationPlan, cand: Candidate) -> Any:
    """The control arm's experiment for one candidate: the plan's experiment restricted to the
    candidate's env, the control baseline and the plan's seeds, with the candidate's configs."""
    doc = dict(load_document(plan.experiment))
    env_cfg, ppo = resolved(plan, cand)
    doc.update(name=f"{plan.name}-{cand.name}", envs=[cand.env], baselines=[plan.control], seeds=list(plan.seeds),
               description=f"calibration {plan.name}: candidate {cand.name}")
    doc["env"] = {**dict(doc.get("env", {})), cand.env: {**dict(doc.get("env", {}).get(cand.env, {})), **env_cfg}}
    doc["ppo"] = {**dict(doc.get("ppo", {})), **ppo}
    doc.pop("ppo_overrides", None)
    # the experiment's claims and excluded seeds are about its own grid: the control arm of a
    # calibration checks no claim, and its seeds are the very ones the experiment excludes
    for key in (CLAIM_KEY, EXCLUDED_KEY):
        doc.pop(key, None)
    return experiment_from_document(doc)


def probe_candidate(plan: CalibrationPlan, cand: Candidate, folder: Path) -> dict[str, float]:
    """The random-policy probe of a candidate, cached in ``folder/probe.json`` by its config."""
    from pgbaselines.run.probe import probe_trial, random_policy_outcomes

    exp = candidate_experiment(plan, cand)
    trial = probe_trial(exp, cand.env, baseline=plan.control)
    key = trial.digest()
    path = folder / "probe.json"
    cached = read_probe(path)
    if cached is not None and cached["digest"] == key and cached["episodes"] == plan.random_episodes:
        return cached["rates"]
    rates = random_policy_outcomes(trial, plan.random_episodes)
    atomic_write_json(path, {"digest": key, "episodes": plan.random_episodes, "rates": rates})
    return rates


PROBE_RATES = ("goal", "trap", "collision", "timeout")


def read_probe(path: Path) -> dict[str, Any] | None:
    """A probe cache file if it is whole and well-formed ({digest, episodes, rates} with a rate in
    [0, 1] for each outcome), else None: a missing or damaged cache is recomputed and replaced."""
    try:
        cached = load_json(path)
    except (FileNotFoundError, ConfigError):
        return None
    if not isinstance(cached, dict) or not isinstance(cached.get("digest"), str):
        return None
    rates = cached.get("rates")
    if not isinstance(cached.get("episodes"), int) or not isinstance(rates, dict):
        return None
    if not all(isinstance(rates.get(k), int | float) and not isinstance(rates.get(k), bool)
               and 0.0 <= rates[k] <= 1.0 for k in PROBE_RATES):
        return None
    return cached


def precondition(target: EnvTarget, rates: Mapping[str, float]) -> tuple[bool, str]:
    if rates["goal"] < target.min_random_goal:
        return False, f"random goal {rates['goal']:.3f} < {target.min_random_goal}"
    if target.random_trap_above_goal and not rates["trap"] > rates["goal"]:
        return False, f"random trap {rates['trap']:.3f} ≤ goal {rates['goal']:.3f}"
    return True, "met"


def _control_results(run_dir: Path, exp: Any) -> list[dict[str, Any]]:
    from pgbaselines.run.store import RunStore

    store = RunStore(run_dir)
    out = []
    for trial in exp.trials():
        path = store.trial_dir(trial) / "result.json"
        if store.is_complete(trial):
            out.append(load_json(path))  # verified by is_complete
    return out


@dataclass(frozen=True)
class Calibration:
    """What ``calibrate`` did: one row per candidate of the plan, the control-arm trials that
    failed in this invocation, and those not started because the ``stop_after`` budget passed."""

    rows: list[dict[str, Any]]
    failed: int = 0
    left: int = 0


REPORT_FILES = ("calibration.md", "candidates.csv")  # what write_calibration_report writes


def check_outputs(plan: CalibrationPlan, out: Path, report: Path | None) -> None:
    """Before any probe or training: ``out`` holds nothing but this plan's candidate folders and
    its default ``report/`` (a folder of other files, or a run folder, would get the calibration
    mixed among them), and ``report`` is a new or empty folder or an earlier calibration report."""
    check_folder_target(out)
    if out.is_dir():
        mine = {c.name for c in plan.candidates} | {"report"}
        others = sorted(p.name for p in out.iterdir() if p.name not in mine)
        if others:
            raise ConfigError(f"--out {out} holds {', '.join(others[:3])}, which are not candidates of "
                              f"{plan.name!r}; give a new or empty folder, or this plan's calibration folder")
    target = report if report is not None else out / "report"
    check_folder_target(target, "--report")
    foreign = (target / "experiment.toml").exists() or not any((target / f).is_file() for f in REPORT_FILES)
    if target.is_dir() and any(target.iterdir()) and foreign:
        raise ConfigError(f"--report {target} is a folder of other files (or a run folder), not a calibration "
                          "report; give a new or empty folder")


def calibrate(plan: CalibrationPlan, out: Path, workers: int, only: list[str] | None = None,
              train: bool = True, stop_after: float | None = None) -> Calibration:
    """Probe every candidate (or ``only`` these), train the control arm on those meeting the
    precondition (resuming), and return one row per candidate of the whole plan. ``stop_after``
    [s] is one wall-time budget for the whole invocation: the first candidate it trains starts
    each worker's first unit whatever the budget (``run --stop-after``); once it has passed, no
    later candidate starts training."""
    from pgbaselines.run.deadline import Deadline
    from pgbaselines.run.runner import run_experiment

    unknown = [n for n in only or [] if n not in {c.name for c in plan.candidates}]
    if unknown:
        raise ConfigError(f"--only: {unknown[0]!r} is not a candidate of {plan.name!r} "
                          f"({', '.join(c.name for c in plan.candidates)})")
    if only is not None and not only:
        raise ConfigError(f"--only names no candidate; give comma-separated names of {plan.name!r}'s candidates "
                          f"({', '.join(c.name for c in plan.candidates)}) or leave the flag out for all")
    chosen = [c for c in plan.candidates if only is None or c.name in only]
    experiments = {c.name: candidate_experiment(plan, c) for c in chosen}  # every one valid before any is written
    deadline, trained, failed, left = Deadline(stop_after), False, 0, 0
    for cand in chosen:
        folder = make_folder(out / cand.name)
        rates = probe_candidate(plan, cand, folder)
        ok, _ = precondition(plan.target(cand.env), rates)
        if not (ok and train):
            continue
        exp = experiments[cand.name]
        if trained and deadline.passed():
            done = len(_control_results(folder / "run", exp)) if (folder / "run").is_dir() else 0
            left += len(exp.trials()) - done
            continue
        summary = run_experiment(exp, folder / "run", workers=workers, stop_after=deadline.remaining(),
                                 command=["pgbaselines", "calibrate", plan.name, "--only", cand.name])
        trained = trained or bool(summary.completed or summary.failed)
        failed, left = failed + len(summary.failed), left + summary.left
    return Calibration(summarize(plan, out), failed, left)


def summarize(plan: CalibrationPlan, out: Path) -> list[dict[str, Any]]:
    """One row per candidate: configs, probe, precondition, control-arm results with their 95 %
    intervals over seeds, distance, pick, and each eligible candidate against the pick
    (``calibration_stats``)."""
    rows: list[dict[str, Any]] = []
    values: dict[str, dict[str, np.ndarray]] = {}  # per-seed rates of every candidate with results
    for cand in plan.candidates:
        target = plan.target(cand.env)
        env_cfg, ppo = resolved(plan, cand)
        row: dict[str, Any] = {"env": cand.env, "candidate": cand.name, "role": "ablation of " + cand.ablation_of
                               if cand.ablation_of else "candidate", "env_config": json.dumps(env_cfg, sort_keys=True),
                               "ppo": json.dumps(ppo, sort_keys=True), "note": cand.note}
        probe_path = out / cand.name / "probe.json"
        probe = read_probe(probe_path)
        rates = probe["rates"] if probe is not None else None
        if rates is None:
            row.update(precondition="not probed")
        else:
            _, why = precondition(target, rates)
            row.update({f"random_{k}": rates[k] for k in ("goal", "trap", "collision", "timeout")}, precondition=why)
        exp = candidate_experiment(plan, cand)
        results = _control_results(out / cand.name / "run", exp) if (out / cand.name / "run").is_dir() else []
        row["seeds_done"] = len(results)
        row["trained_at"] = trained_at(out / cand.name / "run")
        if results:
            targets = (target.target_success, target.target_trap)
            values[cand.name] = per_seed(results)
            row.update(intervals(values[cand.name], targets))
            row["return"] = float(np.nanmean([float(r.get("return", math.nan)) for r in results]))
            row["target_inside"] = bool(row["success_rate_lo"] <= targets[0] <= row["success_rate_hi"]
                                        and row["trap_rate_lo"] <= targets[1] <= row["trap_rate_hi"])
        rows.append(row)
    for target in plan.envs:
        eligible = [r for r in rows if r["env"] == target.id and r["role"] == "candidate" and r["precondition"] == "met"
                    and r["seeds_done"] == len(plan.seeds)]
        if eligible:
            best = min(eligible, key=lambda r: r["distance"])  # min keeps the first of equal distances
            best["picked"] = True
            for r in eligible:
                if r is not best:
                    r.update(difference(values[best["candidate"]], values[r["candidate"]],
                                        (target.target_success, target.target_trap)))
    for r in rows:
        r.setdefault("picked", False)
    return rows


def trained_at(run_dir: Path) -> str:
    """The short git revisions of the invocations that trained trials in ``run_dir`` (comma-separated,
    in order; "" if none did; "unknown" if its run.json is unreadable): the report is written later,
    maybe by other code, so it names the code that made each candidate's numbers."""
    if not run_dir.is_dir():
        return ""
    invocations, problem = read_invocations(run_dir / "run.json")
    revisions = [str(i.get("git_revision", "unknown"))[:7] for i in invocations if i.get("trials_run", 1) > 0]
    return ", ".join(dict.fromkeys(revisions)) or ("unknown" if problem else "")


__all__ = ["CalibrationPlan", "Candidate", "EnvTarget", "calibrate", "load_plan", "summarize",
           "write_calibration_report"]
