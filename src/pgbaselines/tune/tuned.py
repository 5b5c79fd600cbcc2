"""From tuned settings to results: the tuning snapshot and ``tuned.toml``.

``tuned.toml`` is an ordinary experiment: the tuned experiment's grid with every baseline twice,
``<name>`` with its default settings and ``<name>-tuned`` (an alias of the same baseline) with
each cell's best settings in ``[cell."ENV"."<name>-tuned"]``, on the evaluation seeds
(``tune.eval_seeds``, disjoint from the tuning seeds). ``pgbaselines run tuned.toml`` evaluates
both side by side on the same seeds, and its report pairs them (``[tuned].pairs``).

The snapshot (``RUN_DIR/tuning/trials.csv`` and ``importances.csv``) is what the report draws
the optimisation history and the parameter importances from, so that a report needs neither the
database nor its password; it is rewritten at the end of every ``tune`` invocation.
"""

from __future__ import annotations

import copy
import json
import warnings
from pathlib import Path
from typing import Any

import tomli_w

from pgbaselines.core.config_tools import ConfigError
from pgbaselines.run.cells import CELL_KEY, PPO_KEY
from pgbaselines.run.config import ALIAS_KEY, check_name, experiment_from_document
from pgbaselines.run.store import atomic_write_text, write_csv
from pgbaselines.tune.plan import TuningPlan
from pgbaselines.tune.study import StudyState, load_studies, masked, open_storage, study_state

TUNED_SUFFIX = "-tuned"
TUNED_FILE = "tuned.toml"
SNAPSHOT_DIR = "tuning"
TRIAL_COLUMNS = ["env", "baseline", "number", "state", "counted", "best", "defaults", "retry_of", "value",
                 "seed_values", "env_steps", "seconds"]
IMPORTANCE_COLUMNS = ["env", "baseline", "param", "importance"]


def _importances(state: StudyState) -> dict[str, float]:
    """Optuna's default PED-ANOVA importances over the counted complete trials (deterministic);
    its target is the top 10 % of the trials, widened to at least 2 trials (a small study has
    fewer than 20; with one trial in the target every parameter looks alike). Empty with fewer
    than 2 complete trials or an objective that did not vary."""
    import optuna
    from optuna.trial import TrialState

    complete = [t for t in state.counted if t.state == TrialState.COMPLETE]
    if len(complete) < 2 or not complete[0].params or len({t.value for t in complete}) < 2:
        return {}  # PED-ANOVA would split a flat objective equally: a number that means nothing
    study = optuna.create_study(direction="maximize")
    study.add_trials(complete)
    evaluator = optuna.importance.PedAnovaImportanceEvaluator(target_quantile=min(0.5, max(0.1, 2 / len(complete))))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "importances will be equal": the numbers say so themselves
            return optuna.importance.get_param_importances(study, evaluator=evaluator)
    except (RuntimeError, ValueError):
        return {}


def write_snapshot(plan: TuningPlan, studies: dict[str, Any], states: dict[str, StudyState], run_dir: Path) -> None:
    """trials.csv (every trial of every study, grid order) and importances.csv."""
    params = list(dict.fromkeys(p.name for c in plan.cells for p in c.params))
    rows, importances = [], []
    for cell in plan.cells:
        state = states[cell.study_name]
        counted = {t.number for t in state.counted}
        for t in studies[cell.study_name].get_trials(deepcopy=False):
            rows.append({
                "env": cell.env_id, "baseline": cell.baseline, "number": t.number, "state": t.state.name,
                "counted": t.number in counted, "best": state.best is not None and t.number == state.best.number,
                "defaults": bool(t.user_attrs.get("defaults", False)),
                "retry_of": t.system_attrs.get("failed_trial", ""),
                "value": "" if t.value is None else t.value,
                "seed_values": json.dumps(t.user_attrs.get("seed_values", [])),
                "env_steps": t.user_attrs.get("env_steps", ""), "seconds": t.user_attrs.get("seconds", ""),
                **{name: t.params.get(name, "") for name in params},
            })
        for name, value in _importances(state).items():
            importances.append({"env": cell.env_id, "baseline": cell.baseline, "param": name, "importance": value})
    write_csv(run_dir / SNAPSHOT_DIR / "trials.csv", rows, TRIAL_COLUMNS + params)
    write_csv(run_dir / SNAPSHOT_DIR / "importances.csv", importances, IMPORTANCE_COLUMNS)


def tuned_document(plan: TuningPlan, states: dict[str, StudyState], run_dir: Path, url: str) -> dict[str, Any]:
    """The tuned experiment as a document, validated by the experiment loader."""
    exp, spec = plan.experiment, plan.spec
    baselines, sections, pairs = [], {}, {}
    for name in exp.baselines:
        tuned = check_name(f"{name}{TUNED_SUFFIX}", "tuned baseline name")
        if tuned in exp.baselines:
            raise ConfigError(f"baseline {tuned!r} exists in {exp.name!r}, and tuned.toml names the tuned {name!r} "
                              "so; rename it")
        section = copy.deepcopy(dict(exp.baseline.get(name, {})))
        if section:
            sections[name] = section
        sections[tuned] = {**section, ALIAS_KEY: section.get(ALIAS_KEY, name)}
        baselines += [name, tuned]
        pairs[tuned] = name
    cells = copy.deepcopy({env_id: dict(row) for env_id, row in exp.cell.items()})
    best: dict[str, dict[str, Any]] = {}
    for cell in plan.cells:
        state = states[cell.study_name]
        if state.best is None:
            raise ConfigError(f"study {cell.study_name!r} has no complete trial among its {len(state.counted)} "
                              "counted ones (all pruned); rerun with more --trials")
        own = dict(exp.cell.get(cell.env_id, {}).get(cell.baseline, {}))
        ppo = {**own.pop(PPO_KEY, {}), **{p.key: state.best.params[p.name] for p in cell.params if p.scope == "ppo"}}
        entry = {**own, **{p.key: state.best.params[p.name] for p in cell.params if p.scope == "baseline"}}
        if ppo:
            entry[PPO_KEY] = ppo
        cells.setdefault(cell.env_id, {})[f"{cell.baseline}{TUNED_SUFFIX}"] = entry
        defaults = next((t for t in state.counted if t.user_attrs.get("defaults") and t.value is not None), None)
        best.setdefault(cell.env_id, {})[cell.baseline] = {
            "study": cell.study_name, "trial": state.best.number, "value": state.best.value,
            **({"defaults_value": defaults.value} if defaults else {}),
        }
    doc: dict[str, Any] = {
        "name": check_name(f"{exp.name}{TUNED_SUFFIX}", "tuned experiment name"),
        "description": f"Default and tuned settings of {exp.name!r} side by side on evaluation seeds "
                       f"{', '.join(map(str, spec.eval_seeds))}, tuned by `pgbaselines tune` ({spec.trials} trials × "
                       f"{len(spec.seeds)} seeds per env × baseline, objective {spec.metric}).",
        "envs": list(exp.envs), "baselines": baselines, "seeds": list(spec.eval_seeds),
        "iterations": exp.iterations, "save_model": exp.save_model, "tensorboard": exp.tensorboard,
        # how the tuning's trials trained (left out at their defaults, as in the experiment's document)
        **{key: exp.raw[key] for key in ("engine", "env_seeding", "device") if key in exp.raw},
        "ppo": dict(exp.ppo), "ppo_overrides": copy.deepcopy(dict(exp.ppo_overrides)), "baseline": sections,
        "env": copy.deepcopy(dict(exp.env)), "eval": dict(exp.eval), CELL_KEY: cells,
        "tuned": {
            "source": exp.name, "tune_dir": str(Path(run_dir).resolve()), "storage": masked(url),
            "metric": spec.metric, "trials": spec.trials, "seeds": list(spec.seeds), "iterations": spec.iterations,
            "pruner": spec.pruner, "pairs": pairs, "best": best,
            "env_steps_per_study": {env_id: plan.budget(next(c for c in plan.cells if c.env_id == env_id)).total
                                    for env_id in exp.envs},
        },
    }
    doc = {k: v for k, v in doc.items() if v != {}}
    experiment_from_document(doc)  # what `run` will read: it must load
    return doc


def finish(plan: TuningPlan, url: str, run_dir: Path) -> tuple[Path | None, list[str]]:
    """Write the snapshot and, when every study has its trials, tuned.toml. Returns its path
    (None while a study is incomplete) and one line per study."""
    studies = load_studies(plan, open_storage(url))
    states = {name: study_state(study, plan.spec.trials) for name, study in studies.items()}
    write_snapshot(plan, studies, states, run_dir)
    lines = []
    for cell in plan.cells:
        s = states[cell.study_name]
        steps = sum(int(t.user_attrs.get("env_steps", 0)) for t in s.counted)
        best = f"best {s.best.value:.4g} (trial {s.best.number}: {s.best.params})" if s.best else "no complete trial"
        lines.append(f"{cell.label}: {len(s.counted)}/{plan.spec.trials} trials, {steps:,} env steps used of "
                     f"{plan.budget(cell).total:,}, {s.failed} failed; {best}")
    if not all(s.complete(plan.spec.trials) for s in states.values()):
        return None, lines
    doc = tuned_document(plan, states, run_dir, url)
    path = Path(run_dir) / TUNED_FILE
    header = (f"# Written by `pgbaselines tune` from experiment {plan.experiment.name!r}: each cell's best settings "
              f"beside the defaults.\n# Evaluate with: pgbaselines run {path}\n")
    atomic_write_text(path, header + tomli_w.dumps(doc))
    return path, lines
