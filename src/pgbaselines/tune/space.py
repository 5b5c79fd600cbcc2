"""The ``[tune]`` table of an experiment: budget, objective and search space.

::

    [tune]
    trials = 20                 # tuning trials per (env, baseline) study: the same for every baseline
    seeds = [10000, 10001]      # K tuning seeds (disjoint from the evaluation seeds)
    iterations = 100            # PPO iterations per tuning run (default: the experiment's)
    metric = "success_auc"      # objective: the mean over the tuning seeds of this metric
    pruner = "median"           # "none" | "median" (on the running objective after each evaluation)
    sampler_seed = 0            # TPE's seed
    startup_trials = 5          # random trials before TPE models the results (default: trials // 3, 1..10)
    eval_seeds = [0, 1, 2]      # tuned.toml's evaluation seeds (default: the experiment's seeds)

    [tune.space.ppo]            # shared PPO keys, searched for every baseline
    learning_rate = { low = 1e-4, high = 1e-3, log = true }
    n_epochs = { low = 4, high = 10 }           # an integer key gives an integer range
    ent_coef = { choices = [0.0, 0.01] }
    [tune.space.baseline.oc]    # a baseline's own keys (its Config fields)
    gae_lambda = { low = 0.8, high = 1.0, step = 0.05 }

A range is ``low``, ``high`` (low < high) and optionally ``log = true`` (low > 0) or ``step``;
anything else is ``choices``. ``ppo.n_steps`` and ``ppo.n_envs`` cannot be searched: with the
fixed iterations they are the env-step budget every baseline shares.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pgbaselines.core.config_tools import ConfigError, doc_field
from pgbaselines.run.config import Experiment, PPOConfig, registered_baseline

TUNE_TABLE = "tune"
# objective metrics (pgbaselines.tune.objective); every one is maximised
METRICS = ("success_auc", "final_success_rate", "return_auc", "final_return")
PRUNERS = ("none", "median")
BUDGET_KEYS = ("n_steps", "n_envs")  # with `iterations` the env steps of a run: never searched
DEFAULT_TUNING_SEEDS = (10_000, 10_001, 10_002)
RANGE_KEYS = ("low", "high", "log", "step")


@dataclass(frozen=True)
class Param:
    """One searched key: a range (``low``..``high``, log or stepped) or a list of ``choices``."""

    scope: str = doc_field(doc='"ppo" ([tune.space.ppo]) or "baseline" ([tune.space.baseline.NAME])')
    key: str = doc_field(doc="the searched PPOConfig or baseline Config key")
    kind: str = doc_field(doc='"int" | "float" (a range, from the key\'s type) | "choice"')
    low: float | int | None = doc_field(None, "lower bound of a range, inclusive")
    high: float | int | None = doc_field(None, "upper bound of a range, inclusive (> low)")
    log: bool = doc_field(False, "search the range on a log scale (low > 0)")
    step: float | int | None = doc_field(None, "grid step of the range; None = continuous (not with log)")
    choices: tuple[Any, ...] = doc_field((), "the values of a choice (numbers, strings or booleans)")

    @property
    def name(self) -> str:
        """The Optuna parameter name: ``ppo.<key>`` or ``baseline.<key>`` (OC has its own gae_lambda)."""
        return f"{self.scope}.{self.key}"

    def where(self, baseline: str = "") -> str:
        return f"tune.space.ppo.{self.key}" if self.scope == "ppo" else f"tune.space.baseline.{baseline}.{self.key}"

    def suggest(self, trial: Any) -> Any:
        if self.kind == "choice":
            return trial.suggest_categorical(self.name, list(self.choices))
        if self.kind == "int":
            return trial.suggest_int(self.name, int(self.low), int(self.high), step=int(self.step or 1), log=self.log)
        return trial.suggest_float(self.name, float(self.low), float(self.high), step=self.step, log=self.log)

    def probe_values(self) -> list[Any]:
        """Values whose configs must build (the bounds or every choice)."""
        return list(self.choices) if self.kind == "choice" else [self.low, self.high]

    def contains(self, value: Any) -> bool:
        if self.kind == "choice":
            return any(value == c and type(value) is type(c) for c in self.choices)
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        return float(self.low) <= float(value) <= float(self.high) and (
            not self.step or abs((value - self.low) / self.step - round((value - self.low) / self.step)) < 1e-9)

    def describe(self) -> str:
        if self.kind == "choice":
            return "{" + ", ".join(map(repr, self.choices)) + "}"
        extra = ", log" if self.log else (f", step {self.step}" if self.step else "")
        return f"[{self.low}, {self.high}]{extra}" + (" (integers)" if self.kind == "int" else "")


@dataclass(frozen=True, kw_only=True)
class TuneSpec:
    """A validated ``[tune]`` table: each field but the two of ``space`` (``of_space``) is its key
    of the same name (``SPEC_KEYS``), with the field's default; a field without one has a default
    that depends on the experiment (``parse_tune_spec``)."""

    trials: int = doc_field(20, "tuning trials per (env, baseline) study, the same for every baseline")
    seeds: tuple[int, ...] = doc_field(DEFAULT_TUNING_SEEDS, "the tuning seeds, disjoint from the evaluation seeds")
    iterations: int = doc_field(doc="PPO iterations per tuning run; default the experiment's")
    metric: str = doc_field("success_auc", "objective: the mean over the tuning seeds of this metric (METRICS, "
                                           "maximised)")
    pruner: str = doc_field("none", "none | median (on the running objective after each evaluation)")
    sampler_seed: int = doc_field(0, "the TPE sampler's seed")
    startup_trials: int = doc_field(doc="random trials before TPE models the results; default trials // 3 in 1..10")
    eval_seeds: tuple[int, ...] = doc_field(doc="tuned.toml's evaluation seeds; default the experiment's seeds")
    ppo: tuple[Param, ...] = doc_field(doc="[tune.space.ppo]: the shared PPO keys, searched for every baseline",
                                       of_space=True)
    baseline: Mapping[str, tuple[Param, ...]] = doc_field(
        doc="[tune.space.baseline.NAME]: a baseline's own Config keys", factory=dict, of_space=True)

    def params_for(self, name: str) -> tuple[Param, ...]:
        """The space of one baseline's studies: the shared PPO keys, then its own."""
        return (*self.ppo, *self.baseline.get(name, ()))

    def study_digest(self, name: str) -> str:
        """What a study's trials depend on besides the base trial (trials may grow)."""
        blob = json.dumps({"seeds": self.seeds, "iterations": self.iterations, "metric": self.metric,
                           "pruner": self.pruner, "params": [dataclasses.asdict(p) for p in self.params_for(name)]},
                          sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


# the keys of [tune]: TuneSpec's fields of the same name, and the space of the other two
SPEC_KEYS = (*(f.name for f in dataclasses.fields(TuneSpec) if not f.metadata.get("of_space")), "space")


def _numeric_kind(annotation: Any) -> str:
    """"int" / "float" for a (possibly optional) number field, else "choice"."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)] if typing.get_origin(annotation) in (
        typing.Union, types.UnionType) else [annotation]
    if args == [int]:
        return "int"
    if args in ([float], [float, int], [int, float]):
        return "float"
    return "choice"


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def parse_param(scope: str, key: str, spec: Any, annotation: Any, where: str) -> Param:
    """One entry of the space, checked: ranges non-empty, log ranges positive, types matching."""
    if not isinstance(spec, dict):
        raise ConfigError(f"{where} must be a table such as {{low = 1e-4, high = 1e-3, log = true}} or "
                          f"{{choices = [...]}}, got {spec!r}")
    if "choices" in spec:
        return _parse_choices(scope, key, spec, where)
    return _parse_range(scope, key, spec, annotation, where)


def _parse_choices(scope: str, key: str, spec: dict[str, Any], where: str) -> Param:
    """A ``{choices = [...]}`` entry: a non-empty list of distinct numbers, strings or booleans, alone."""
    if set(spec) != {"choices"}:
        extra = sorted(set(spec) - {"choices"})[0]
        raise ConfigError(f"{where}: {extra!r} cannot go with choices; give either choices or low/high")
    choices = spec["choices"]
    if not isinstance(choices, list) or not choices:
        raise ConfigError(f"{where}: choices must be a non-empty list, got {choices!r}")
    if not all(isinstance(c, bool | int | float | str) for c in choices):
        raise ConfigError(f"{where}: choices must be numbers, strings or booleans, got {choices!r}")
    if len({json.dumps(c) for c in choices}) != len(choices):
        raise ConfigError(f"{where}: choices must be distinct, got {choices!r}")
    return Param(scope, key, "choice", choices=tuple(choices))


def _parse_range(scope: str, key: str, spec: dict[str, Any], annotation: Any, where: str) -> Param:
    """A ``{low, high, log?, step?}`` entry of a number key; a float key's bounds become floats."""
    unknown = sorted(set(spec) - set(RANGE_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; give low, high (and log or step) or choices")
    if "low" not in spec or "high" not in spec:
        raise ConfigError(f"{where}: a range needs both low and high (or give choices)")
    low, high, log, step = spec["low"], spec["high"], spec.get("log", False), spec.get("step")
    kind = _numeric_kind(annotation)
    if kind == "choice":
        raise ConfigError(f"{where}: {key} is not a number; give choices = [...] instead of a range")
    _check_range(key, kind, low, high, log, step, where)
    if kind == "float":
        low, high, step = float(low), float(high), None if step is None else float(step)
    return Param(scope, key, kind, low=low, high=high, log=log, step=step)


def _check_range(key: str, kind: str, low: Any, high: Any, log: Any, step: Any, where: str) -> None:
    """ConfigError for bounds of the wrong type, an empty range, a log range not above 0 or a bad step."""
    if not (_number(low) and _number(high)):
        raise ConfigError(f"{where}: low and high must be numbers, got {low!r} and {high!r}")
    if kind == "int" and not (isinstance(low, int) and isinstance(high, int) and (step is None or
                                                                                  isinstance(step, int))):
        raise ConfigError(f"{where}: {key} is an integer key; give integer low, high and step, got {low!r}, {high!r}")
    if not low < high:
        raise ConfigError(f"{where}: empty range: low ({low}) must be below high ({high})")
    if not isinstance(log, bool):
        raise ConfigError(f"{where}: log must be true or false, got {log!r}")
    if log and not low > 0:
        raise ConfigError(f"{where}: a log range needs low > 0, got {low}")
    if step is not None and (not _number(step) or not step > 0 or log):
        raise ConfigError(f"{where}: step must be a number > 0 and cannot go with log, got {step!r}")
    if step is not None and step > high - low:
        raise ConfigError(f"{where}: step ({step}) is wider than the range [{low}, {high}]")


def _table(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"[{where}] must be a table, got {value!r}")
    return value


def _seed_list(value: Any, where: str) -> tuple[int, ...]:
    if (not isinstance(value, list) or not value
            or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**31 for s in value)):
        raise ConfigError(f"{where} must be a non-empty list of integers in [0, 2^31), got {value!r}")
    if len(set(value)) != len(value):
        raise ConfigError(f"{where} must be distinct, got {value!r}")
    return tuple(value)


MAX_TUNING_TRIALS = 100_000  # per study; also the bound of the other counts of [tune] except the seed
MAX_SEED = 2**32 - 1


def _int(value: Any, where: str, minimum: int, maximum: int = MAX_TUNING_TRIALS) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not minimum <= value <= maximum:
        raise ConfigError(f"{where} must be an integer in [{minimum}, {maximum:,}], got {value!r}")
    return value


def _choice(value: Any, where: str, valid: tuple[str, ...]) -> str:
    if value not in valid:
        raise ConfigError(f"{where}: {value!r} is not valid; choose one of {', '.join(map(repr, valid))}")
    return value


def parse_space(space: dict[str, Any], exp: Experiment) -> tuple[tuple[Param, ...], dict[str, tuple[Param, ...]]]:
    """(shared PPO params, each baseline's own params); unknown keys name the valid ones."""
    unknown = sorted(set(space) - {"ppo", "baseline"})
    if unknown:
        raise ConfigError(f"unknown key 'tune.space.{unknown[0]}'; valid keys: baseline, ppo")
    hints = typing.get_type_hints(PPOConfig)
    tunable = [f.name for f in dataclasses.fields(PPOConfig) if f.name not in BUDGET_KEYS]
    ppo = []
    for key, spec in _table(space.get("ppo", {}), "tune.space.ppo").items():
        if key in BUDGET_KEYS:
            raise ConfigError(f"tune.space.ppo.{key} cannot be tuned: with the iterations, ppo.n_steps × ppo.n_envs "
                              f"is the env-step budget every baseline shares; tunable PPO keys: {', '.join(tunable)}")
        if key not in hints:
            raise ConfigError(f"unknown key 'tune.space.ppo.{key}'; tunable PPO keys: {', '.join(tunable)}")
        ppo.append(parse_param("ppo", key, spec, hints[key], f"tune.space.ppo.{key}"))
    own: dict[str, tuple[Param, ...]] = {}
    for name, table in _table(space.get("baseline", {}), "tune.space.baseline").items():
        if name not in exp.baselines:
            raise ConfigError(f"[tune.space.baseline.{name!r}] names a baseline not in this experiment; "
                              f"valid: {', '.join(exp.baselines)}")
        cls = registered_baseline(name, exp.baseline.get(name, {}))
        fields = typing.get_type_hints(cls.Config)
        params = []
        for key, spec in _table(table, f"tune.space.baseline.{name}").items():
            if key not in fields:
                raise ConfigError(f"unknown key 'tune.space.baseline.{name}.{key}'; keys of {name!r}: "
                                  f"{', '.join(fields) or '(none)'}")
            params.append(parse_param("baseline", key, spec, fields[key], f"tune.space.baseline.{name}.{key}"))
        own[name] = tuple(params)
    for name in exp.baselines:
        if not ppo and not own.get(name):
            raise ConfigError(f"tune.space gives {name!r} nothing to tune; add shared keys under [tune.space.ppo] "
                              f"or its own under [tune.space.baseline.{name}]")
    return tuple(ppo), own


def parse_tune_spec(exp: Experiment, trials: int | None = None) -> TuneSpec:
    """The experiment's validated ``[tune]`` table; ``trials`` overrides ``tune.trials``."""
    table = exp.raw.get(TUNE_TABLE)
    if not table:
        raise ConfigError(f"experiment {exp.name!r} has no [tune] table; declare the search space there "
                          "(see the packaged experiment tune-quick)")
    unknown = sorted(set(table) - set(SPEC_KEYS))
    if unknown:
        raise ConfigError(f"unknown key 'tune.{unknown[0]}'; valid keys: {', '.join(SPEC_KEYS)}")
    default = {f.name: f.default for f in dataclasses.fields(TuneSpec)}
    n_trials = _int(table.get("trials", default["trials"]) if trials is None else trials,
                    "--trials" if trials is not None else "tune.trials", 1)
    ppo, own = parse_space(_table(table.get("space", {}), "tune.space"), exp)
    return TuneSpec(
        trials=n_trials,
        seeds=_seed_list(table.get("seeds", list(default["seeds"])), "tune.seeds"),
        iterations=_int(table.get("iterations", exp.iterations), "tune.iterations", 1, 10_000_000),
        metric=_choice(table.get("metric", default["metric"]), "tune.metric", METRICS),
        pruner=_choice(table.get("pruner", default["pruner"]), "tune.pruner", PRUNERS),
        sampler_seed=_int(table.get("sampler_seed", default["sampler_seed"]), "tune.sampler_seed", 0, MAX_SEED),
        startup_trials=_int(table.get("startup_trials", max(1, min(10, n_trials // 3))), "tune.startup_trials", 0),
        eval_seeds=_seed_list(table.get("eval_seeds", list(exp.seeds)), "tune.eval_seeds"),
        ppo=ppo,
        baseline=own,
    )
