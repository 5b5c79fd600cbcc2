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
    env_seeding = "v3"              # version of the random streams (pgbaselines.envs.seeding))
    device = "cpu"                  # torch device of the vectorized engine's update
    bootstrap_reps = 50000          # the report's bootstrap replicates per interval (≥ 100)

A trial is a pure function of its ``TrialConfig`` (which includes the seed): the same config
gives the same numbers. Unknown keys and bad values raise ``ConfigError`` naming the key and
the valid choices.

Also: ``ppo = {...}`` in a [baseline.<name>] section and ``[cell."<env>".<name>]`` tables give one
baseline or one (env, baseline) cell its own keys (``pgbaselines.run.cells``); ``[sweep]`` adds
one-at-a-time variants of the baselines (``pgbaselines.run.sweep``); ``[tune]`` is the search
space of ``pgbaselines tune`` and ``[tuned]`` the provenance it writes into tuned.toml (``pgbaselines.tune``).
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.resources
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pgbaselines.core.config_tools import ConfigError, build_config, check_field_value, doc_field, parse_value
from pgbaselines.core.limits import load_toml
from pgbaselines.envs import check_env_id
from pgbaselines.run.cells import cell_settings, check_cell_settings, check_cell_tables
from pgbaselines.run.claims import parse_claims, parse_excluded, parse_sequential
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
BOOTSTRAP_REPS_KEY, BOOTSTRAP_REPS_RANGE = "bootstrap_reps", (100, 10_000_000)  # read by report.build too


@dataclass(frozen=True)
class Experiment:
    """A validated experiment: the grid envs × baselines × seeds and what each trial gets.

    Every field is a top-level key of the experiment file of the same name and type (a list for a
    tuple, a table for a mapping), unless its metadata says ``document=False``; its default is the
    key's default. ``experiment_from_document`` reads them by these fields, so a new field is a new
    key without a second list to edit. The fields are in the order of the run folder's
    experiment.toml (``raw``).
    """

    name: str = doc_field(doc="experiment name (the run folder's default name)")
    description: str = doc_field("", "free text shown in the report")
    envs: tuple[str, ...] = doc_field(("pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"), "env ids of the grid")
    baselines: tuple[str, ...] = doc_field(("vpi",), "baseline names or aliases of the grid")
    seeds: tuple[int, ...] = doc_field((0,), "trial seeds, shared by every baseline (paired comparison)")
    iterations: int = doc_field(10, "PPO iterations of n_steps × n_envs env steps each")
    save_model: bool = doc_field(True, "write each trial's model.zip")
    tensorboard: bool = doc_field(False, "write TensorBoard event files (sb3 engine only)")
    # ``omit_at_default``: in the resolved document only when not at the default, so that the run
    # folders made before these keys existed keep resuming (their experiment.toml is compared as text)
    engine: str = doc_field("sb3", "see pgbaselines.run.trial_config.ENGINES", omit_at_default=True)
    env_seeding: str = doc_field("v3", "version of the trials' random streams (pgbaselines.envs.seeding)",
                                 omit_at_default=True)
    device: str = doc_field("cpu", "torch device of the vectorized engine's update", omit_at_default=True)
    ppo: Mapping[str, Any] = doc_field(doc="[ppo]: PPOConfig keys of every trial", factory=dict)
    ppo_overrides: Mapping[str, Mapping[str, Any]] = doc_field(
        doc="[ppo_overrides.ENV]: PPO keys of one env", factory=dict)
    baseline: Mapping[str, Mapping[str, Any]] = doc_field(
        doc="[baseline.NAME]: the baseline's Config keys (``use`` makes an alias)", factory=dict)
    env: Mapping[str, Mapping[str, Any]] = doc_field(doc="[env.ENV]: the env's Config keys", factory=dict)
    eval: Mapping[str, Any] = doc_field(doc="[eval]: EvalConfig keys", factory=dict)
    cell: Mapping[str, Mapping[str, Mapping[str, Any]]] = doc_field(
        doc="[cell.ENV.NAME]: one cell's baseline keys and ppo table (pgbaselines.run.cells)", factory=dict)

    raw: Mapping[str, Any] = doc_field(doc="the resolved TOML document, for the run folder", factory=dict,
                                       document=False)
    selection: Mapping[str, tuple[Any, ...]] = doc_field(doc="run only these (see load_experiment)", factory=dict,
                                                         document=False)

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


@dataclass(frozen=True)
class DocumentKeys:
    """The top-level keys of an experiment file that are not ``Experiment`` fields: tables other
    readers take from the run folder's document (``Experiment.raw``), checked when the experiment
    loads. Only their names, types and docs are used (the class is never built)."""

    bootstrap_reps: int = doc_field(50_000, "the report's bootstrap replicates per interval, in [100, 10,000,000] "
                                            "(pgbaselines.report.build)", omit_at_default=True)
    tune: Mapping[str, Any] = doc_field(doc="[tune]: the search space of pgbaselines tune (pgbaselines.tune.space)",
                                        factory=dict)
    tuned: Mapping[str, Any] = doc_field(doc="[tuned]: the provenance pgbaselines tune writes into tuned.toml",
                                         factory=dict)
    excluded_seeds: tuple[Mapping[str, Any], ...] = doc_field(
        (), "[[excluded_seeds]]: seeds that chose something and never count (pgbaselines.run.claims)")
    claim: tuple[Mapping[str, Any], ...] = doc_field(
        (), "[[claim]]: what the report checks (pgbaselines.run.claims)")
    sweep: Mapping[str, Any] = doc_field(doc="[sweep]: one-at-a-time variants of the baselines (pgbaselines.run.sweep)",
                                         factory=dict)
    sequential: Mapping[str, Any] = doc_field(doc="[sequential]: run --until-decided's error rate and equivalence "
                                                  "band (pgbaselines.run.claims.SequentialConfig)", factory=dict)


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


def _toml_type(annotation: Any, where: str) -> type:
    """The TOML type of a key whose field has this annotation: a list for a tuple, a table for a mapping."""
    if _entries(annotation) is not None:
        return dict
    origin = typing.get_origin(annotation) or annotation
    if origin in (str, int, float, bool):
        return origin
    if origin in (tuple, list):
        return list
    raise TypeError(f"{where}: no TOML type for {annotation!r}; give it a str, int, float, bool, tuple or Mapping type")


def _entries(annotation: Any) -> Any:
    """The value annotation of a ``Mapping[str, V]`` annotation (V), None for any other."""
    origin = typing.get_origin(annotation) or annotation
    if not (isinstance(origin, type) and issubclass(origin, Mapping)):
        return None
    args = typing.get_args(annotation)
    return args[1] if len(args) == 2 else Any


def document_fields() -> list[tuple[dataclasses.Field[Any], Any]]:
    """(field, annotation) of every top-level key of an experiment file, in the order of the resolved
    document: the ``Experiment`` fields that are keys, then ``DocumentKeys``."""
    out = []
    for cls in (Experiment, DocumentKeys):
        hints = typing.get_type_hints(cls)
        out += [(f, hints[f.name]) for f in dataclasses.fields(cls) if f.metadata.get("document", True)]
    return out


def _fields(cls: type) -> dict[str, dataclasses.Field[Any]]:
    return {f.name: f for f in dataclasses.fields(cls)}


def _default(f: dataclasses.Field[Any]) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def _document_form(value: Any) -> Any:
    """A field's value as the resolved document holds it: tuples as lists, mappings as plain dicts."""
    if isinstance(value, Mapping):
        return {k: _document_form(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_document_form(v) for v in value]
    return value


def _validate_keys(document: Mapping[str, Any]) -> None:
    """Unknown keys and values of the wrong TOML type, both from the fields (``document_fields``)."""
    keys = {f.name: annotation for f, annotation in document_fields()}
    for key, value in document.items():
        if key not in keys:
            raise ConfigError(f"unknown experiment key {key!r}; valid keys: {', '.join(sorted(keys))}")
        expected = _toml_type(keys[key], f"Experiment.{key}")
        accepted = (int, float) if expected is float else expected  # TOML's 1 is a number too
        if not isinstance(value, accepted) or (expected in (int, float) and isinstance(value, bool)):
            raise ConfigError(f"experiment key {key!r} must be a {expected.__name__}, got {value!r}")
        entry = _entries(keys[key])
        if entry is None or _entries(entry) is None:
            continue
        # a table of tables ([env.ENV], [cell.ENV.NAME]): each entry is a table too
        inner = "keys" if _entries(_entries(entry)) is None else "tables"
        for sub, item in value.items():
            if not isinstance(item, dict):
                raise ConfigError(f"[{key}.{sub!r}] must be a table of {inner}, got {item!r}")


def _names(value: Any, key: str) -> tuple[str, ...]:
    """A non-empty list of distinct strings (each one trial folder level)."""
    if not isinstance(value, list | tuple) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{key} must be a non-empty list of strings, got {value!r}")
    if len(set(value)) != len(value):
        dup = next(v for v in value if list(value).count(v) > 1)
        raise ConfigError(f"{key}: {dup!r} is listed twice; each must appear once")
    return tuple(value)


def experiment_from_document(document: Mapping[str, Any]) -> Experiment:
    """Validate a TOML document into an ``Experiment`` (every referenced name must exist). Each
    key goes to the ``Experiment`` field of its name (``document_fields``), defaults from the fields."""
    if SWEEP_KEY in document:  # expanded into extra named baseline variants (pgbaselines.run.sweep)
        return experiment_with_sweep(document, experiment_from_document)

    _validate_keys(document)
    if "name" not in document:
        raise ConfigError("experiment needs a name (top-level key 'name')")
    hints = typing.get_type_hints(Experiment)
    given = {f.name: document[f.name] for f in dataclasses.fields(Experiment) if f.name in document
             and f.metadata.get("document", True)}
    # lists as tuples and tables as plain dicts (copies: the document stays the caller's); the
    # element types are checked below, after the checks that name what a key must hold
    exp = Experiment(**{k: tuple(v) if isinstance(v, list) else _document_form(v) for k, v in given.items()})
    envs, baselines = _checked_names(exp)
    _check_counts(document, exp)
    _check_sections(exp, envs, baselines)
    check_cell_tables(exp.cell, envs, baselines)
    parse_claims(document, envs, baselines), parse_excluded(document, envs), parse_sequential(document)
    # every field in its typed form (a field added without a check of its own is still typed)
    exp = dataclasses.replace(exp, **{k: check_field_value(k, getattr(exp, k), hints[k]) for k in given})
    exp = dataclasses.replace(exp, raw=_resolved_document(document, exp, hints))
    _check_tensorboard(exp)
    _build_sub_configs(exp, envs, baselines)
    check_cell_settings(exp)
    return exp


def _checked_names(exp: Experiment) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(envs, baselines) of the experiment, its name, each env id and each registered baseline checked."""
    check_name(exp.name, "name")
    envs = _names(list(exp.envs), "envs")
    for env_id in envs:
        check_env_id(env_id)
    baselines = _names(list(exp.baselines), "baselines")
    for name in baselines:
        check_name(name, "baselines")
        registered_baseline(name, exp.baseline.get(name, {}))
    return envs, baselines


def _check_counts(document: Mapping[str, Any], exp: Experiment) -> None:
    """The seeds, the bootstrap replicates, the ``[tuned]`` table and the iterations."""
    seeds = exp.seeds
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**31 for s in seeds):
        raise ConfigError(f"seeds must be a non-empty list of integers in [0, 2^31), got {list(seeds)}")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds must be distinct, got {list(seeds)}")
    reps = document.get(BOOTSTRAP_REPS_KEY, _default(_fields(DocumentKeys)[BOOTSTRAP_REPS_KEY]))
    if not BOOTSTRAP_REPS_RANGE[0] <= reps <= BOOTSTRAP_REPS_RANGE[1]:
        raise ConfigError(f"{BOOTSTRAP_REPS_KEY} must be in [100, 10000000], got {reps}")
    if "tuned" in document:
        check_tuned_table(document["tuned"])
    if exp.iterations <= 0:
        raise ConfigError(f"iterations must be > 0, got {exp.iterations}")


def _check_sections(exp: Experiment, envs: tuple[str, ...], baselines: tuple[str, ...]) -> None:
    """Each key of ``[ppo_overrides]`` and ``[env]`` names an env of this experiment, of ``[baseline]`` a baseline."""
    for section, valid in (("ppo_overrides", envs), ("env", envs), ("baseline", baselines)):
        for key in getattr(exp, section):
            if key not in valid:
                raise ConfigError(
                    f"[{section}.{key!r}] names something not in this experiment; valid: {', '.join(valid)}"
                )


def _resolved_document(document: Mapping[str, Any], exp: Experiment, hints: Mapping[str, Any]) -> dict[str, Any]:
    """The document with defaults filled in (empty tables and lists left out): what the run folder
    records and compares."""
    resolved = {}
    for f, _ in document_fields():  # an Experiment field (in ``hints``) or a DocumentKeys one
        value = getattr(exp, f.name) if f.name in hints else document.get(f.name, _default(f))
        if not (f.metadata.get("omit_at_default") and value == _default(f)):
            resolved[f.name] = _document_form(value)
    return {k: v for k, v in resolved.items() if v not in ({}, [])}


def _check_tensorboard(exp: Experiment) -> None:
    """``tensorboard = true`` needs the tensorboard package installed."""
    if exp.tensorboard:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise ConfigError(
                'tensorboard = true needs the tensorboard package: pip install -c constraints.txt ".[tensorboard]"'
            ) from None


def _build_sub_configs(exp: Experiment, envs: tuple[str, ...], baselines: tuple[str, ...]) -> None:
    """Build every sub-config once now so that a bad key fails before any trial starts."""
    TrialConfig(experiment=exp.name, env_id=envs[0], baseline="vpi", seed=0, ppo=PPOConfig(), eval=EvalConfig(),
                **exp.shared_trial_keys())
    for env_id in envs:
        build_config(PPOConfig, {**exp.ppo, **exp.ppo_overrides.get(env_id, {})}, where="ppo")
    build_config(EvalConfig, exp.eval, where="eval")
    for name in baselines:
        section = exp.baseline.get(name, {})
        typed_baseline_config(name, registered_baseline(name, section).name, section)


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
        if (twice := next((c for i, c in enumerate(chosen) if c in chosen[:i]), None)) is not None:
            raise ConfigError(f"{flag}: {twice!r} is given twice; name each once")
        selection[key] = tuple(chosen)
    return dataclasses.replace(exp, selection=selection)
