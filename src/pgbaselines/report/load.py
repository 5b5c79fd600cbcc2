"""Read a run folder (complete or partial) into plain records and pandas frames.

The planned grid comes from ``experiment.toml`` resolved by ``experiment_from_document`` (the
file stores the document as written, so defaults such as the env list are only known after
resolving it). A trial counts as *complete* exactly when the runner would skip it: its
``result.json`` exists and its ``config.json`` digest is the planned trial's digest. Folders
without ``result.json`` (running or crashed) and folders of another config (a ``--force``
reuse) are counted but excluded from every number and figure, so a partial report never mixes
in half-trained policies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pgbaselines.envs.outcomes import EPISODE_OUTCOMES, SUCCESS
from pgbaselines.run.claims import ExcludedSeeds, excluded_seeds
from pgbaselines.run.invocation_log import read_invocations
from pgbaselines.run.store import trial_problem
from pgbaselines.run.trial_files import read_json_file

OUTCOMES = tuple(o.name for o in EPISODE_OUTCOMES)  # success, trap, collision, timeout
RATE_COLUMNS = tuple(o.rate_column for o in EPISODE_OUTCOMES)
FINAL_WINDOW = 10  # iterations averaged for the "final training return" (rollout returns are noisy)
SUCCESS_THRESHOLD = 0.8  # "steps to 80 % success": first eval at or above this success rate

TRIALS_COLUMNS = [
    "env", "baseline", "seed", "iterations", "timesteps",
    *RATE_COLUMNS, "final_return", "final_length", "final_training_return", "mean_training_return",
    "steps_to_80pct_success", "wall_seconds", "counted",
]
CURVES_COLUMNS = ["env", "baseline", "seed", "iteration", "timesteps"]  # then one column per series


@dataclass
class TrialData:
    """One trial folder: its resolved config, its result (None while incomplete) and its series."""

    env_id: str
    baseline: str
    seed: int
    folder: Path
    config: dict[str, Any]
    result: dict[str, Any] | None
    status: str  # "complete" | "incomplete" | "damaged" (claims complete, fails the check) | "stale"
    problem: str = ""  # why a damaged trial is not complete (store.trial_problem)
    progress: pd.DataFrame = field(default_factory=pd.DataFrame)
    evals: pd.DataFrame = field(default_factory=pd.DataFrame)
    counted: bool = True  # False: its seed chose something on its env ([[excluded_seeds]])

    @property
    def complete(self) -> bool:
        return self.status == "complete"


@dataclass
class RunData:
    """A run folder: the experiment, the invocations and every trial folder found."""

    run_dir: Path
    document: dict[str, Any]
    run_info: dict[str, Any]
    name: str
    description: str
    envs: tuple[str, ...]
    baselines: tuple[str, ...]
    seeds: tuple[int, ...]
    planned: dict[tuple[str, str, int], dict[str, Any]]  # (env, baseline, seed) → trial config
    trials: list[TrialData]
    grid_note: str = ""  # why the planned grid could not be resolved exactly, if so
    excluded: tuple[ExcludedSeeds, ...] = ()  # seeds that never count, and why

    def is_excluded(self, env: str, seed: int) -> bool:
        return any(e.covers(env, seed) for e in self.excluded)

    def complete_trials(self, env: str | None = None, baseline: str | None = None,
                        counted: bool = True) -> list[TrialData]:
        """Complete trials (of the seeds that count unless ``counted=False``)."""
        return [
            t for t in self.trials
            if t.complete and (t.counted or not counted) and (env is None or t.env_id == env)
            and (baseline is None or t.baseline == baseline)
        ]

    def cell_counts(self) -> list[tuple[str, str, int, int]]:
        """(env, baseline, complete trials, planned trials) for every cell of the grid, over the
        seeds that count."""
        out = []
        for env in self.envs:
            seeds = [s for s in self.seeds if not self.is_excluded(env, s)]
            for name in self.baselines:
                planned = sum(1 for key in self.planned if key[0] == env and key[1] == name
                              and not self.is_excluded(env, key[2])) if self.planned else len(seeds)
                out.append((env, name, len(self.complete_trials(env, name)), planned))
        return out

    @property
    def partial(self) -> bool:
        return any(done < planned for _, _, done, planned in self.cell_counts())

    def env_rank(self, env: str) -> tuple[int, str]:
        return (self.envs.index(env), env) if env in self.envs else (len(self.envs), env)

    def baseline_rank(self, name: str) -> tuple[int, str]:
        return (self.baselines.index(name), name) if name in self.baselines else (len(self.baselines), name)

    def trial_budget(self, env: str) -> dict[str, int] | None:
        """iterations, n_steps, n_envs of the env's trials (the same for every baseline)."""
        for (e, _, _), cfg in sorted(self.planned.items(), key=lambda kv: (kv[0][1], kv[0][2])):
            if e == env:
                return {"iterations": int(cfg["iterations"]), "n_steps": int(cfg["ppo"]["n_steps"]),
                        "n_envs": int(cfg["ppo"]["n_envs"])}
        for t in self.trials:
            if t.env_id == env:
                return {"iterations": int(t.config["iterations"]), "n_steps": int(t.config["ppo"]["n_steps"]),
                        "n_envs": int(t.config["ppo"]["n_envs"])}
        return None


def _read_json(path: Path) -> dict[str, Any] | None:
    """The JSON object in ``path``, or None when it is missing, unreadable or not an object."""
    data, problem = read_json_file(path)
    return data if problem is None and isinstance(data, dict) else None


def _run_info(run_dir: Path) -> dict[str, Any]:
    """run.json's invocations, each with only its well-typed fields, and ``log_problem``: what
    was missing or left out of it, if anything (a damaged log must not stop a report)."""
    invocations, problem = read_invocations(run_dir / "run.json")
    return {"invocations": invocations, "log_problem": problem}


def _read_frame(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except (OSError, pd.errors.EmptyDataError, pd.errors.ParserError):
        return pd.DataFrame()


def _planned_grid(document: dict[str, Any]) -> tuple[tuple[str, ...], tuple[str, ...], tuple[int, ...],
                                                     dict[tuple[str, str, int], dict[str, Any]], str]:
    from pgbaselines.core.config_tools import ConfigError
    from pgbaselines.run.config import experiment_from_document

    try:
        exp = experiment_from_document(document)
    except (ConfigError, KeyError, TypeError, ValueError) as err:
        envs = tuple(document.get("envs", ()))
        baselines = tuple(document.get("baselines", ()))
        seeds = tuple(document.get("seeds", ()))
        return envs, baselines, seeds, {}, f"the experiment could not be resolved ({err}); grid from experiment.toml"
    planned = {}
    for trial in exp.trials():
        cfg = trial.to_dict()
        cfg["digest"] = trial.digest()
        planned[(trial.env_id, trial.baseline, trial.seed)] = cfg
    return exp.envs, exp.baselines, exp.seeds, planned, ""


def load_run(run_dir: Path) -> RunData:
    """Read ``run_dir`` (written by ``pgbaselines run``); raises FileNotFoundError without
    ``experiment.toml``."""
    run_dir = Path(run_dir)
    from pgbaselines.core.config_tools import ConfigError
    from pgbaselines.core.limits import load_toml

    try:
        document = load_toml(run_dir / "experiment.toml")
    except ConfigError as err:
        why = str(err).removeprefix(f"{run_dir / 'experiment.toml'}: ")
        raise ConfigError(f"{run_dir / 'experiment.toml'} is damaged ({why}); the run folder cannot be read") from None
    run_info = _run_info(run_dir)
    envs, baselines, seeds, planned, note = _planned_grid(document)
    trials = []
    for folder in sorted(p.parent for p in run_dir.glob("*/*/seed-*/config.json")):
        stored = _read_json(folder / "config.json")
        cfg = stored.get("trial") if stored else None
        try:
            key = (str(cfg["env_id"]), str(cfg["baseline"]), int(cfg["seed"]))  # type: ignore[index]
        except (KeyError, TypeError, ValueError):
            continue  # not a trial's config: nothing to report (a rerun redoes the folder)
        result = _read_json(folder / "result.json")
        problem = trial_problem(folder)  # the runner's own test of completeness
        if not (folder / "result.json").exists():
            status = "incomplete"
        elif problem is not None:
            status, result = "damaged", None
        elif planned and (key not in planned or planned[key]["digest"] != stored.get("digest")):
            status = "stale"
        else:
            status = "complete"
        trial = TrialData(*key, folder=folder, config=cfg, result=result, status=status, problem=problem or "")
        if trial.complete:
            trial.progress = _read_frame(folder / "progress.csv")
            trial.evals = _read_frame(folder / "eval.csv")
        trials.append(trial)
    # Grid axes not in experiment.toml (unresolvable document): take them from the folders.
    if not envs:
        envs = tuple(dict.fromkeys(t.env_id for t in trials))
    if not baselines:
        baselines = tuple(dict.fromkeys(t.baseline for t in trials))
    if not seeds:
        seeds = tuple(sorted({t.seed for t in trials}))
    excluded = _excluded(document, envs)
    for t in trials:
        t.counted = not any(e.covers(t.env_id, t.seed) for e in excluded)
    run = RunData(
        run_dir=run_dir, document=document, run_info=run_info, name=str(document.get("name", run_dir.name)),
        description=str(document.get("description", "")), envs=envs, baselines=baselines, seeds=seeds,
        planned=planned, trials=trials, grid_note=note, excluded=excluded,
    )
    run.trials.sort(key=lambda t: (run.env_rank(t.env_id), run.baseline_rank(t.baseline), t.seed))
    return run


def _excluded(document: dict[str, Any], envs: tuple[str, ...]) -> tuple[ExcludedSeeds, ...]:
    from pgbaselines.core.config_tools import ConfigError

    try:
        return excluded_seeds(document, envs)
    except ConfigError as err:  # the run loaded this document, so only a hand-edited file gets here
        raise ConfigError(f"experiment.toml: {err}") from None


# ---- per-trial numbers -----------------------------------------------------------------------
def _float(value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return math.nan
    return out


def steps_to_success(evals: pd.DataFrame, threshold: float = SUCCESS_THRESHOLD) -> float:
    """Env steps of the first evaluation whose success rate is ≥ ``threshold`` (NaN if never)."""
    column = f"eval/{SUCCESS.rate_column}"
    if evals.empty or column not in evals or "timesteps" not in evals:
        return math.nan
    hit = evals.loc[evals[column] >= threshold, "timesteps"]
    return float(hit.iloc[0]) if len(hit) else math.nan


def final_training_return(progress: pd.DataFrame, window: int = FINAL_WINDOW) -> float:
    """Mean training-rollout return over the last ``window`` iterations (NaN iterations, where
    no episode ended, are skipped)."""
    if progress.empty or "rollout/episode_return" not in progress:
        return math.nan
    tail = progress.sort_values("iteration")["rollout/episode_return"].tail(window).dropna()
    return float(tail.mean()) if len(tail) else math.nan


def trial_row(trial: TrialData) -> dict[str, Any]:
    """One row of trials.csv."""
    result = trial.result or {}
    last_eval = trial.evals.sort_values("iteration").iloc[-1] if not trial.evals.empty else pd.Series(dtype=float)

    def final(key: str) -> float:
        value = _float(result.get(key))
        return value if not math.isnan(value) else _float(last_eval.get(f"eval/{key}"))

    return {
        "env": trial.env_id,
        "baseline": trial.baseline,
        "seed": trial.seed,
        "iterations": int(result.get("iterations", len(trial.progress))),
        "timesteps": int(result.get("timesteps", 0)),
        **{key: final(key) for key in RATE_COLUMNS},
        "final_return": final("return"),
        "final_length": final("length"),
        "final_training_return": final_training_return(trial.progress),
        "mean_training_return": _float(result.get("mean_training_return")),
        "steps_to_80pct_success": steps_to_success(trial.evals),
        "wall_seconds": _float(result.get("wall_seconds")),
        "counted": trial.counted,
    }


def trials_frame(run: RunData) -> pd.DataFrame:
    """One row per complete trial, in grid order (env, baseline, seed); ``counted`` is False for
    a trial of an excluded seed (listed, never in a headline number)."""
    rows = [trial_row(t) for t in run.complete_trials(counted=False)]
    frame = pd.DataFrame(rows, columns=TRIALS_COLUMNS)
    return frame.astype({"seed": int, "iterations": int, "timesteps": int}) if len(frame) else frame


def curves_frame(run: RunData) -> pd.DataFrame:
    """Every complete trial's progress.csv and eval.csv series, wide: one row per trial ×
    iteration (env, baseline, seed, iteration, timesteps), one column per series; eval.csv's
    columns only on the iterations that evaluated, empty cells where a series has no value (an
    iteration in which no episode ended has no outcome rate)."""
    parts = []
    for t in run.complete_trials():
        frames = []
        for frame, steps_column in ((t.progress, "time/total_timesteps"), (t.evals, "timesteps")):
            if frame.empty or "iteration" not in frame:
                continue
            wide = frame.apply(pd.to_numeric, errors="coerce").rename(columns={steps_column: "timesteps"})
            if "timesteps" not in wide:
                wide["timesteps"] = np.nan
            frames.append(wide.set_index("iteration"))
        if not frames:
            continue
        merged = frames[0]
        for other in frames[1:]:  # eval.csv beside progress.csv: their series names differ ("eval/…")
            merged = merged.join(other.drop(columns="timesteps"), how="outer")
            merged["timesteps"] = merged["timesteps"].fillna(other["timesteps"])
        merged = merged.reset_index()
        merged.insert(0, "env", t.env_id)
        merged.insert(1, "baseline", t.baseline)
        merged.insert(2, "seed", t.seed)
        parts.append(merged)
    if not parts:
        return pd.DataFrame(columns=CURVES_COLUMNS)
    out = pd.concat(parts, ignore_index=True)
    out["iteration"] = out["iteration"].astype(int)
    out["timesteps"] = out["timesteps"].astype("Int64")
    order = {
        "env": _rank_map(out["env"].unique(), run.env_rank),
        "baseline": _rank_map(out["baseline"].unique(), run.baseline_rank),
    }
    out = out.sort_values(
        ["env", "baseline", "seed", "iteration"],
        key=lambda col: col.map(order[col.name]) if col.name in order else col,
        kind="mergesort",
    )
    series_columns = sorted(c for c in out.columns if c not in CURVES_COLUMNS)
    return out[[*CURVES_COLUMNS, *series_columns]].reset_index(drop=True)


def _rank_map(values: Any, rank: Any) -> dict[str, int]:
    """Names → integer sort keys in grid order (pandas sorts integers, not tuples, reliably)."""
    return {name: i for i, name in enumerate(sorted(values, key=rank))}


def series(trials: list[TrialData], metric: str, source: str = "progress") -> pd.DataFrame:
    """A metric as iterations × seeds (one column per trial, indexed by iteration)."""
    columns = {}
    for t in trials:
        frame = t.progress if source == "progress" else t.evals
        if frame.empty or metric not in frame:
            continue
        columns[t.seed] = pd.to_numeric(frame.set_index("iteration")[metric], errors="coerce")
    return pd.DataFrame(columns).sort_index() if columns else pd.DataFrame()
