"""Experiments: a TOML file → a validated ``Experiment`` → one ``TrialConfig`` per grid cell.

An experiment file looks like this (every key optional except ``name``)::

    name = "quick"
    envs = ["pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"]
    baselines = ["vpi", "oc", "stein", "qprop"]
    seeds = [0, 1]
    iterations = 20                 # PPO iterations of n_steps × n_envs env steps each

    [ppo]                           # PPOConfig fields
    n_steps = 512
    [ppo_overrides."pgbaselines/QuadTrap-v1"]   # per-env PPO overrides
    gamma = 0.99
    [baseline.oc]                   # per-baseline config (the baseline's Config fields)
    horizon = 40
    [baseline.oc-authors]           # an alias: list "oc-authors" in `baselines` to run oc again
    use = "oc"                      # with another config, side by side
    bootstrap = "oc"
    [env."pgbaselines/CarNav-v1"]   # env config (the env's Config fields)
    timeout_penalty = -400.0
    [eval]                          # EvalConfig fields
    every_iterations = 5
    engine = "vectorized"           # "sb3" (default) or "vectorized": every seed of a cell in one process
    env_seeding = "v2"              # per-copy env seeds (pgbaselines.envs.seeding; "v1" = seed + i)
    device = "cpu"                  # torch device of the vectorized engine's update
    bootstrap_reps = 50000          # the report's bootstrap replicates per interval (≥ 100)

A trial is a pure function of its ``TrialConfig`` (which includes the seed): the same config
gives the same numbers. Unknown keys and bad values raise ``ConfigError`` naming the key and
the valid choices.

Also: ``ppo = {...}`` in a [baseline.<name>] section and ``[cell."<env>".<name>]`` tables give one
baseline or one (env, baseline) cell its own keys (``pgbaselines.run.cells``); ``[sweep]`` adds
one-at-a-time variants of the baselines (``pgbaselines.run.sweep``); ``[tune]`` is the search
space of ``pgbaselines tune`` and ``[tuned]`` the provenance it writes into tuned.toml
(``pgbaselines.tune``).
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.resources
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pgbaselines.core.config_tools import ConfigError, build_config, doc_field, parse_value
from pgbaselines.core.limits import load_toml
from pgbaselines.envs import check_env_id
from pgbaselines.run.cells import CELL_KEY, cell_settings, check_cell_settings, check_cell_tables
from pgbaselines.run.claims import CLAIM_KEY, EXCLUDED_KEY, parse_claims, parse_excluded
from pgbaselines.run.sweep import SWEEP_KEY, experiment_with_sweep
from pgbaselines.run.trial_config import (
    ALIAS_KEY,
    EvalConfig,
    PPOConfig,
    TrialConfig,
    check_name,
    registered_baseline,
    typed_baseline_config,
    typed_env_config,
    without_alias,
)
from pgbaselines.run.tuned_table import check_tuned_table

__all__ = ["ALIAS_KEY", "SWEEP_KEY", "TUNE_KEYS", "EvalConfig", "Experiment", "PPOConfig", "TrialConfig",
           "apply_overrides", "check_env_id", "check_name", "experiment_from_document", "load_document",
           "load_experiment", "packaged_experiments", "registered_baseline", "without_alias"]

PACKAGED_EXPERIMENTS = "pgbaselines.experiments"
# Tables read by other commands (`pgbaselines tune`, the report), kept in the run folder's document.
TUNE_KEYS = ("tune", "tuned")  # the search space (pgbaselines.tune.space) and tuned.toml's provenance
BOOTSTRAP_REPS_KEY = "bootstrap_reps"  # read by the report (pgbaselines.report.build); 50,000 by default


@dataclass(frozen=True)
class Experiment:
    """A validated experiment: the grid envs × baselines × seeds and what each trial gets."""

    name: str = doc_field(doc="experiment name (the run folder's default name)")
    description: str = doc_field(doc="free text shown in the report")
    envs: tuple[str, ...] = doc_field(doc="env ids of the grid")
    baselines: tuple[str, ...] = doc_field(doc="baseline names or aliases of the grid")
    seeds: tuple[int, ...] = doc_field(doc="trial seeds, shared by every baseline (paired comparison)")
    iterations: int = doc_field(doc="PPO iterations of n_steps × n_envs env steps each")
    ppo: Mapping[str, Any] = doc_field(doc="[ppo]: PPOConfig keys of every trial")
    ppo_overrides: Mapping[str, Mapping[str, Any]] = doc_field(doc="[ppo_overrides.ENV]: PPO keys of one env")
    baseline: Mapping[str, Mapping[str, Any]] = doc_field(
        doc="[baseline.NAME]: the baseline's Config keys (``use`` makes an alias)")
    env: Mapping[str, Mapping[str, Any]] = doc_field(doc="[env.ENV]: the env's Config keys")
    eval: Mapping[str, Any] = doc_field(doc="[eval]: EvalConfig keys")
    save_model: bool = doc_field(doc="write each trial's model.zip")
    tensorboard: bool = doc_field(doc="write TensorBoard event files (sb3 engine only)")
    raw: Mapping[str, Any] = doc_field(doc="the resolved TOML document, for the run folder")

    engine: str = doc_field("sb3", "see pgbaselines.run.trial_config.ENGINES")
    env_seeding: str = doc_field("v2", 'per-copy env seeds (pgbaselines.envs.seeding); "v1" = seed + i')
    device: str = doc_field("cpu", "torch device of the vectorized engine's update")
    selection: Mapping[str, tuple[Any, ...]] = doc_field(doc="run only these (see load_experiment)", factory=dict)
    cell: Mapping[str, Mapping[str, Mapping[str, Any]]] = doc_field(doc="see pgbaselines.run.cells", factory=dict)

    def shared_trial_keys(self) -> dict[str, Any]:
        """The ``TrialConfig`` keys every trial of this experiment shares, each from this
        experiment's field of the same name (the ``experiment_wide`` fields of ``TrialConfig``)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(TrialConfig)
                if f.metadata.get("experiment_wide")}

    def trials(self) -> list[TrialConfig]:
        """The grid (restricted to ``selection``), seed-major: every env × baseline cell of seed k
        comes before seed k + 1, so a grid stopped part-way has balanced cells. The same seeds
        serve every baseline (paired comparison)."""
        pick = {key: set(values) for key, values in self.selection.items()}
        # per (env, baseline): a baseline entry and a [cell] may add PPO and baseline keys (run.cells)
        settings = {(e, name): cell_settings(self, e, name) for e in self.envs for name in self.baselines}
        ppo = {key: build_config(PPOConfig, keys, where="ppo") for key, (keys, _) in settings.items()}
        ev = build_config(EvalConfig, self.eval, where="eval")
        # every key resolved once into the typed configs (defaults included: the digest and
        # config.json hold the values that make the numbers; a changed default is a changed trial)
        env_cfg = {env_id: typed_env_config(env_id, self.env.get(env_id, {})) for env_id in self.envs}
        classes = {name: registered_baseline(name, self.baseline.get(name, {})).name for name in self.baselines}
        base_cfg = {key: typed_baseline_config(key[1], classes[key[1]], section)
                    for key, (_, section) in settings.items()}
        shared = self.shared_trial_keys()
        out = []
        for seed in self.seeds:
            for env_id in self.envs:
                for name in self.baselines:
                    if any(value not in pick.get(key, {value}) for key, value in
                           (("seeds", seed), ("envs", env_id), ("baselines", name))):
                        continue
                    out.append(TrialConfig(
                        experiment=self.name, env_id=env_id, baseline=name, seed=seed, ppo=ppo[env_id, name], eval=ev,
                        env_config=env_cfg[env_id], baseline_config=base_cfg[env_id, name],
                        baseline_class=classes[name], **shared))
        return out


_TOP_KEYS = {
    "name": str,
    "description": str,
    "envs": list,
    "baselines": list,
    "seeds": list,
    "iterations": int,
    "ppo": dict,
    "ppo_overrides": dict,
    "baseline": dict,
    "env": dict,
    "eval": dict,
    "save_model": bool,
    "tensorboard": bool,
    "engine": str,
    "env_seeding": str,
    "device": str,
    BOOTSTRAP_REPS_KEY: int,
    CELL_KEY: dict,
    SWEEP_KEY: dict,
    CLAIM_KEY: list,  # what the report checks (pgbaselines.run.claims)
    EXCLUDED_KEY: list,  # seeds that chose something and never count
    **dict.fromkeys(TUNE_KEYS, dict),
}


def apply_overrides(document: dict[str, Any], assignments: list[str]) -> dict[str, Any]:
    """Apply ``key.sub=value`` assignments. Quoted segments may contain dots:
    ``env."pgbaselines/CarNav-v1".timeout_penalty=-400``."""
    doc = copy.deepcopy(document)
    for assignment in assignments:
        if "=" not in assignment:
            raise ConfigError(f"--set {assignment!r}: expected key=value, e.g. ppo.n_steps=256")
        key, value = assignment.split("=", 1)
        try:
            node: Any = tomllib.loads(f"{key.strip()} = 0")
        except tomllib.TOMLDecodeError:
            raise ConfigError(f"--set {assignment!r}: {key!r} is not a valid dotted key") from None
        parts = []
        while isinstance(node, dict):
            (k,) = node.keys()
            parts.append(k)
            node = node[k]
        target = doc
        for part in parts[:-1]:
            target = target.setdefault(part, {})
            if not isinstance(target, dict):
                raise ConfigError(f"--set {assignment!r}: {part!r} is not a table")
        target[parts[-1]] = parse_value(value.strip())
    return doc


def _validate_keys(document: Mapping[str, Any]) -> None:
    for key, value in document.items():
        if key not in _TOP_KEYS:
            raise ConfigError(f"unknown experiment key {key!r}; valid keys: {', '.join(sorted(_TOP_KEYS))}")
        expected = _TOP_KEYS[key]
        if not isinstance(value, expected) or (expected is int and isinstance(value, bool)):
            raise ConfigError(f"experiment key {key!r} must be a {expected.__name__}, got {value!r}")
    for key in ("ppo_overrides", "env", "baseline"):  # tables of tables
        for sub, value in document.get(key, {}).items():
            if not isinstance(value, dict):
                raise ConfigError(f"[{key}.{sub!r}] must be a table of keys, got {value!r}")


def _names(value: Any, key: str) -> tuple[str, ...]:
    """A non-empty list of distinct strings (each one trial folder level)."""
    if not isinstance(value, list | tuple) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{key} must be a non-empty list of strings, got {value!r}")
    if len(set(value)) != len(value):
        dup = next(v for v in value if list(value).count(v) > 1)
        raise ConfigError(f"{key}: {dup!r} is listed twice; each must appear once")
    return tuple(value)


_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Experiment)}


def experiment_from_document(document: Mapping[str, Any]) -> Experiment:
    """Validate a TOML document into an ``Experiment`` (every referenced name must exist)."""
    if SWEEP_KEY in document:  # expanded into extra named baseline variants (pgbaselines.run.sweep)
        return experiment_with_sweep(document, experiment_from_document)

    _validate_keys(document)
    if "name" not in document:
        raise ConfigError("experiment needs a name (top-level key 'name')")
    check_name(document["name"], "name")
    envs = _names(document.get("envs", ["pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"]), "envs")
    for env_id in envs:
        check_env_id(env_id)
    baselines = _names(document.get("baselines", ["vpi"]), "baselines")
    for name in baselines:
        check_name(name, "baselines")
        registered_baseline(name, document.get("baseline", {}).get(name, {}))
    seeds = tuple(document.get("seeds", [0]))
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**31 for s in seeds):
        raise ConfigError(f"seeds must be a non-empty list of integers in [0, 2^31), got {list(seeds)}")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds must be distinct, got {list(seeds)}")
    reps = document.get(BOOTSTRAP_REPS_KEY, 50_000)
    if not isinstance(reps, int) or isinstance(reps, bool) or reps < 100 or reps > 10_000_000:
        raise ConfigError(f"{BOOTSTRAP_REPS_KEY} must be in [100, 10000000], got {reps}")
    if "tuned" in document:
        check_tuned_table(document["tuned"])
    iterations = document.get("iterations", 10)
    if not isinstance(iterations, int) or isinstance(iterations, bool) or iterations <= 0:
        raise ConfigError(f"iterations must be > 0, got {iterations}")
    for section, valid in (("ppo_overrides", envs), ("env", envs), ("baseline", baselines)):
        for key in document.get(section, {}):
            if key not in valid:
                raise ConfigError(
                    f"[{section}.{key!r}] names something not in this experiment; valid: {', '.join(valid)}"
                )
    check_cell_tables(document.get(CELL_KEY, {}), envs, baselines)
    parse_claims(document, envs, baselines)
    parse_excluded(document, envs)
    exp = Experiment(
        name=document["name"],
        description=document.get("description", ""),
        envs=envs,
        baselines=baselines,
        seeds=seeds,
        iterations=iterations,
        ppo=dict(document.get("ppo", {})),
        ppo_overrides={k: dict(v) for k, v in document.get("ppo_overrides", {}).items()},
        baseline={k: dict(v) for k, v in document.get("baseline", {}).items()},
        env={k: dict(v) for k, v in document.get("env", {}).items()},
        eval=dict(document.get("eval", {})),
        save_model=document.get("save_model", True),
        tensorboard=document.get("tensorboard", False),
        engine=document.get("engine", _DEFAULTS["engine"]),
        env_seeding=document.get("env_seeding", _DEFAULTS["env_seeding"]),
        device=document.get("device", _DEFAULTS["device"]),
        raw={},
        cell={env_id: {k: dict(v) for k, v in row.items()} for env_id, row in document.get(CELL_KEY, {}).items()},
    )
    # The resolved document (defaults filled in) is what the run folder records and compares.
    resolved = {
        "name": exp.name, "description": exp.description, "envs": list(envs), "baselines": list(baselines),
        "seeds": list(seeds), "iterations": iterations, "save_model": exp.save_model, "tensorboard": exp.tensorboard,
        # engine, seeding scheme and device only when not at their defaults, so that the run folders
        # made before these keys existed keep resuming (their experiment.toml is compared as text)
        **{k: getattr(exp, k) for k in ("engine", "env_seeding", "device") if getattr(exp, k) != _DEFAULTS[k]},
        **({BOOTSTRAP_REPS_KEY: reps} if reps != 50_000 else {}),
        "ppo": exp.ppo, "ppo_overrides": exp.ppo_overrides, "baseline": exp.baseline, "env": exp.env, "eval": exp.eval,
        CELL_KEY: exp.cell, **{key: document.get(key, {}) for key in TUNE_KEYS},
        **{key: document.get(key, []) for key in (EXCLUDED_KEY, CLAIM_KEY)},
    }
    exp = dataclasses.replace(exp, raw={k: v for k, v in resolved.items() if v not in ({}, [])})
    if exp.tensorboard:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise ConfigError(
                'tensorboard = true needs the tensorboard package: pip install -c constraints.txt ".[tensorboard]"'
            ) from None
    # Build every sub-config once now so that a bad key fails before any trial starts.
    TrialConfig(experiment=exp.name, env_id=envs[0], baseline="vpi", seed=0, ppo=PPOConfig(), eval=EvalConfig(),
                **exp.shared_trial_keys())
    for env_id in envs:
        build_config(PPOConfig, {**exp.ppo, **exp.ppo_overrides.get(env_id, {})}, where="ppo")
    build_config(EvalConfig, exp.eval, where="eval")
    for name in baselines:
        section = exp.baseline.get(name, {})
        typed_baseline_config(name, registered_baseline(name, section).name, section)
    check_cell_settings(exp)
    return exp


def packaged_experiments() -> dict[str, Path]:
    root = importlib.resources.files(PACKAGED_EXPERIMENTS)
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def load_document(source: str) -> dict[str, Any]:
    """A packaged experiment name (``quick``, ``paper``, …) or a path to a TOML file."""
    packaged = packaged_experiments()
    if source in packaged:
        path = packaged[source]
    else:
        path = Path(source)
        if not path.is_file():
            raise ConfigError(
                f"experiment {source!r} is neither a packaged experiment ({', '.join(sorted(packaged))}) "
                "nor an existing TOML file"
            )
    return load_toml(path)


def load_experiment(
    source: str,
    assignments: list[str] | None = None,
    envs: list[str] | None = None,
    baselines: list[str] | None = None,
    seeds: list[int] | None = None,
) -> Experiment:
    """Load an experiment; ``envs``/``baselines``/``seeds`` select a part of its grid to run (the
    run folder still records, and resumes, the whole experiment). To change the grid itself use
    ``--set envs=[...]`` etc."""
    exp = experiment_from_document(apply_overrides(load_document(source), assignments or []))
    selection: dict[str, tuple[Any, ...]] = {}
    for key, chosen, flag in (("envs", envs, "--envs"), ("baselines", baselines, "--baselines"),
                              ("seeds", seeds, "--seeds")):
        if not chosen:
            continue
        grid = getattr(exp, key)
        outside = [c for c in chosen if c not in grid]
        if outside:
            raise ConfigError(
                f"{flag}: {outside[0]!r} is not in experiment {exp.name!r} ({key}: {', '.join(map(str, grid))}); "
                f"use --set {key}=[...] to change the grid"
            )
        selection[key] = tuple(chosen)
    return dataclasses.replace(exp, selection=selection)
